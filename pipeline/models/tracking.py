"""The tracking N2C (issue 22, 4c): measured speed / steering history + desired speed / steering over the
next horizon -> throttle, brake, torque, trained by hindsight relabelling (pipeline.dataset.tracking).

Input row (physical units, pipeline.dataset.tracking.sample_matrix): [speed at history_offsets, steer at
history_offsets, desired speed at speed_offsets, desired steer at steer_offsets]; the last history
offset is 0 (now). The net encodes it relative to now: (v_0, steer_0, the history minus now, the desired
future minus now), standardises that with statistics of the training samples (buffers), runs an MLP and
maps its output back to the targets' scale (buffers): so a desired future above the measured speed reads
as "accelerate", whatever the speed, and the closed loop's speed error is a desired change like any other.

A plain module (no state): one row per step. `numpy_forward()` gives the same function in numpy for a
control loop (a step is a few small matrix products; torch's per-call overhead would dominate).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh}


class TrackingNet(nn.Module):
    """forward(x [B, 2 n_hist + n_speed + n_steer] physical) -> [B, n_out] (throttle, brake, torque,
    unclipped)."""

    kind = "tracking"

    def __init__(self, history_offsets: Sequence[int] = (-20, -10, -5, 0),
                 speed_offsets: Sequence[int] = (10, 25, 50), steer_offsets: Sequence[int] = (10,),
                 hidden: Sequence[int] = (64, 64), activation: str = "relu", n_out: int = 3):
        super().__init__()
        self.history_offsets = [int(o) for o in history_offsets]
        self.speed_offsets = [int(o) for o in speed_offsets]
        self.steer_offsets = [int(o) for o in steer_offsets]
        if not self.history_offsets or self.history_offsets[-1] != 0 or max(self.history_offsets) > 0:
            raise ValueError(f"history_offsets must be <= 0 and end at 0, got {self.history_offsets}")
        for name, o in (("speed_offsets", self.speed_offsets), ("steer_offsets", self.steer_offsets)):
            if not o or min(o) < 1:
                raise ValueError(f"{name} must be >= 1, got {o}")
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        self.n_hist, self.n_speed, self.n_steer = (len(self.history_offsets), len(self.speed_offsets),
                                                   len(self.steer_offsets))
        self.n_in = 2 * self.n_hist + self.n_speed + self.n_steer
        self.n_features = self.n_in  # (v0, s0), history - now (2 (n_hist - 1)), desired - now
        layers: list[nn.Module] = []
        width = self.n_features
        for h in hidden:
            layers += [nn.Linear(width, int(h)), ACTIVATIONS[activation]()]
            width = int(h)
        layers.append(nn.Linear(width, int(n_out)))
        self.mlp = nn.Sequential(*layers)
        self.register_buffer("feature_mean", torch.zeros(self.n_features))
        self.register_buffer("feature_std", torch.ones(self.n_features))
        self.register_buffer("target_mean", torch.zeros(int(n_out)))
        self.register_buffer("target_std", torch.ones(int(n_out)))

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """[B, n_in] physical input rows -> [B, n_features] relative (not yet standardised) features."""
        nh, nv = self.n_hist, self.n_speed
        vh, sh = x[:, :nh], x[:, nh:2 * nh]
        vf, sf = x[:, 2 * nh:2 * nh + nv], x[:, 2 * nh + nv:]
        v0, s0 = vh[:, -1:], sh[:, -1:]
        return torch.cat([v0, s0, vh[:, :-1] - v0, sh[:, :-1] - s0, vf - v0, sf - s0], dim=1)

    def set_scaling(self, X: np.ndarray, Y: np.ndarray) -> None:
        """Standardisation of the features and targets from training samples X [n, n_in], Y [n, n_out]."""
        with torch.no_grad():
            f = self.encode(torch.as_tensor(np.asarray(X), dtype=torch.float32)).double()
            y = torch.as_tensor(np.asarray(Y), dtype=torch.float64)
            for buf, a in ((self.feature_mean, f.mean(0)), (self.feature_std, f.std(0, unbiased=False)),
                           (self.target_mean, y.mean(0)), (self.target_std, y.std(0, unbiased=False))):
                if buf is self.feature_std or buf is self.target_std:
                    a = torch.where(a > 1e-9, a, torch.ones_like(a))
                buf.copy_(a.float())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (self.encode(x) - self.feature_mean) / self.feature_std
        return self.mlp(z) * self.target_std + self.target_mean

    def numpy_forward(self) -> Callable[[np.ndarray], np.ndarray]:
        """The same function on one float64 input row [n_in] in numpy (weights copied now)."""
        nh, nv = self.n_hist, self.n_speed
        lin = [(m.weight.detach().double().numpy().copy(), m.bias.detach().double().numpy().copy())
               for m in self.mlp if isinstance(m, nn.Linear)]
        relu = isinstance(self.mlp[1], nn.ReLU) if len(self.mlp) > 1 else True
        fm, fs = (b.detach().double().numpy().copy() for b in (self.feature_mean, self.feature_std))
        tm, ts = (b.detach().double().numpy().copy() for b in (self.target_mean, self.target_std))

        def f(x: np.ndarray) -> np.ndarray:
            vh, sh = x[:nh], x[nh:2 * nh]
            v0, s0 = vh[-1], sh[-1]
            z = np.concatenate([x[:2 * nh][[nh - 1, 2 * nh - 1]], vh[:-1] - v0, sh[:-1] - s0,
                                x[2 * nh:2 * nh + nv] - v0, x[2 * nh + nv:] - s0])
            z = (z - fm) / fs
            for i, (w, b) in enumerate(lin):
                z = w @ z + b
                if i < len(lin) - 1:
                    z = np.maximum(z, 0.0) if relu else np.tanh(z)
            return z * ts + tm

        return f
