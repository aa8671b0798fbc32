"""Causal input features computed inside a controller: the paper's interface stays (speed and steering
angle histories in), and the net sees their rates of change as well (acceleration, steering rate).

`CausalHistory` keeps the last `k` (standardised) input samples as streaming state, so that a net run step
by step (`N2CController`) sees exactly what a whole-sequence run (`run_sequence`) sees. Before a run has `k`
samples of its own, the missing past is its first sample repeated (edge padding): the derivative of a run's
first step is 0, never a jump from an invented zero. Its state is (buffer [B, k, n], has_past [B, 1, 1]);
the all-zero state (what a bounded-context restart writes, and None) means "no past yet".

`CausalFeatures` appends, per lag L of `lags`, the scaled difference (x_t - x_{t-L}) * scale of every
input channel: a causal derivative over L steps, which at 50 Hz and L = 5 is the change over 0.1 s. The
scale (one per lag and channel) makes each derivative feature about unit variance on the training data
(`derivative_scale`); it is part of the model's config, so a saved model rebuilds with it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from pipeline.models.layers import State

N_STATE = 2  # tensors of a CausalHistory's state


class CausalHistory(nn.Module):
    """forward(x [B, T, n], state) -> (padded [B, k + T, n], state): the k samples before each run of x
    (edge-padded where the run has no past yet) followed by x."""

    def __init__(self, n_in: int, k: int):
        super().__init__()
        if k < 1:
            raise ValueError(f"history length must be >= 1, got {k}")
        self.n_in, self.k = int(n_in), int(k)

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        first = x[:, :1].expand(x.shape[0], self.k, x.shape[2])
        if state is None:
            past = first
        else:
            buf, has_past = state
            past = torch.where(has_past > 0, buf, first)
        full = torch.cat([past, x], dim=1)
        return full, (full[:, full.shape[1] - self.k:], x.new_ones(x.shape[0], 1, 1))


def split_state(state: State | None, n: int = N_STATE) -> tuple[State | None, State | None]:
    """(the first n tensors, the rest) of a flat state, or (None, None)."""
    if state is None:
        return None, None
    return tuple(state[:n]), tuple(state[n:])


class CausalFeatures(nn.Module):
    """[B, T, n_in] standardised inputs -> [B, T, n_in * (1 + len(lags))]: the inputs, then for each lag
    the scaled causal differences of every channel. State: a CausalHistory's (N_STATE tensors)."""

    def __init__(self, n_in: int, lags: Sequence[int] = (5,), scale: Sequence[float] | None = None):
        super().__init__()
        self.lags = [int(v) for v in lags]
        if not self.lags or min(self.lags) < 1:
            raise ValueError(f"lags must be positive step counts, got {list(lags)}")
        self.n_in = int(n_in)
        n_deriv = self.n_in * len(self.lags)
        s = torch.ones(n_deriv) if scale is None else torch.as_tensor(scale, dtype=torch.float32).reshape(-1)
        if s.numel() != n_deriv:
            raise ValueError(f"scale needs {n_deriv} values (lags x inputs), got {s.numel()}")
        self.register_buffer("scale", s.to(torch.float32))
        self.history = CausalHistory(self.n_in, max(self.lags))
        self.out_features = self.n_in + n_deriv

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        full, state = self.history(x, state)
        k, T = self.history.k, x.shape[1]
        diffs = [x - full[:, k - lag:k - lag + T] for lag in self.lags]
        return torch.cat([x, torch.cat(diffs, dim=2) * self.scale], dim=2), state


def derivative_scale(X: np.ndarray, lags: Sequence[int]) -> list[float]:
    """1 / std of x_t - x_{t-L} over standardised windows X [n, T, n_in], per lag and channel (the order
    of CausalFeatures' scale); 1 where a difference never varies."""
    out: list[float] = []
    for lag in lags:
        d = X[:, int(lag):] - X[:, :-int(lag)]
        sd = d.reshape(-1, X.shape[2]).std(axis=0) if d.size else np.zeros(X.shape[2])
        out += [float(1.0 / v) if v > 1e-12 else 1.0 for v in sd]
    return out


def build_features(n_in: int, features: dict | None) -> CausalFeatures | None:
    """The feature layer a net's `features` config asks for (None or {}: the paper's plain inputs)."""
    if not features:
        return None
    return CausalFeatures(n_in, **features)
