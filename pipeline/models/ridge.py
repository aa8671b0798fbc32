"""Linear baselines a trained net must beat: ridge regressions from a causal window of the (standardised)
inputs to the targets, fitted in closed form on the training windows (`fit_ridge`), run as sequence nets.

Two feature sets (`features`):
- "raw": the last `length` samples of every input channel (speed and steering-angle history), flat;
- "physics": every input's level and its causal difference over `lag` steps (acceleration and steering
  rate), and the square of the channels in `squares` (speed squared: drag): the realistic linear floor.

The model streams like the nets (pipeline.models.features.CausalHistory: edge padding before a run has
its own past), so `run_sequence` and `N2CController` predict with it as with any controller.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from pipeline.models.features import CausalHistory
from pipeline.models.layers import State

FEATURE_SETS = ("raw", "physics")
ALPHAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)  # ridge penalties tried on the validation windows


class RidgeWindow(nn.Module):
    """forward(x [B, T, n_in] standardised, state) -> (y [B, T, n_out], state): y_t = W f_t + b, f_t
    the features of the causal window ending at t. weight / bias are buffers (nothing to train)."""

    kind = "sequence"

    def __init__(self, n_in: int = 2, n_out: int = 3, features: str = "raw", length: int = 50,
                 lag: int = 5, squares: Sequence[int] = (0,)):
        super().__init__()
        if features not in FEATURE_SETS:
            raise ValueError(f"features must be one of {FEATURE_SETS}, got {features!r}")
        self.n_in, self.n_out, self.feature_set = int(n_in), int(n_out), features
        self.length, self.lag, self.squares = int(length), int(lag), [int(i) for i in squares]
        k = self.length - 1 if features == "raw" else self.lag
        self.history = CausalHistory(self.n_in, max(k, 1))
        self.n_features = (self.n_in * self.length if features == "raw"
                           else 2 * self.n_in + len(self.squares))
        self.register_buffer("weight", torch.zeros(self.n_out, self.n_features))
        self.register_buffer("bias", torch.zeros(self.n_out))

    def features(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        """[B, T, n_features] features of every step, and the streaming state."""
        full, state = self.history(x, state)
        k, T = self.history.k, x.shape[1]
        if self.feature_set == "raw":
            win = full[:, k - (self.length - 1):].unfold(1, self.length, 1)  # [B, T, n_in, length]
            return win.reshape(x.shape[0], T, -1), state
        diff = x - full[:, k - self.lag:k - self.lag + T]
        return torch.cat([x, diff, x[..., self.squares] ** 2], dim=2), state

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        f, state = self.features(x, state)
        return f @ self.weight.T + self.bias, state


def ridge_solve(F: np.ndarray, Y: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """(W [n_out, n_f], b [n_out]) minimising |Y - F W^T - b|^2 + alpha |W_s|^2 on standardised features
    (the penalty is scale-free: features are standardised on F, then the weights mapped back)."""
    mu, sd = F.mean(axis=0), F.std(axis=0)
    sd = np.where(sd > 1e-12, sd, 1.0)
    Z = (F - mu) / sd
    ym = Y.mean(axis=0)
    A = Z.T @ Z + alpha * np.eye(Z.shape[1])
    Ws = np.linalg.solve(A, Z.T @ (Y - ym)).T  # [n_out, n_f]
    W = Ws / sd
    return W, ym - W @ mu


def fit_ridge(model: RidgeWindow, X: np.ndarray, Y: np.ndarray, train: np.ndarray, val: np.ndarray,
              alphas: Sequence[float] = ALPHAS) -> dict[str, float]:
    """Fit `model` on windows X [n, T, n_in] (standardised) -> Y [n, T, n_out], one sample per window (its
    last step, which has the whole causal window inside it): alpha chosen by validation RMSE on `val`,
    then refitted on every window of X (the gap windows of the split too). Returns {alpha, val_rmse}."""
    with torch.no_grad():
        F = model.features(torch.as_tensor(X, dtype=torch.float32))[0][:, -1].double().numpy()
    Yl = np.asarray(Y, dtype=np.float64)[:, -1]
    best = (np.inf, float(alphas[0]))
    if len(val):
        for a in alphas:
            W, b = ridge_solve(F[train], Yl[train], float(a))
            rmse = float(np.sqrt(((F[val] @ W.T + b - Yl[val]) ** 2).mean()))
            if rmse < best[0]:
                best = (rmse, float(a))
    W, b = ridge_solve(F, Yl, best[1])
    with torch.no_grad():
        model.weight.copy_(torch.as_tensor(W, dtype=torch.float32))
        model.bias.copy_(torch.as_tensor(b, dtype=torch.float32))
    return {"alpha": best[1], "val_rmse": best[0]}
