"""Batches of controller windows for training: deterministic shuffling, the paper's training-only
augmentations (mirror, time warping, Gaussian input noise, white or correlated in time) and input
standardisation.

Augmentation works in physical units (mirroring negates the steering angle and the steering torque
about zero, which standardised values are not centred on), then the inputs are standardised with the
training statistics. Every random draw of an epoch comes from `np.random.default_rng([seed, epoch])`, so
an epoch's batches are a pure function of (seed, epoch): a resumed training replays them exactly.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pipeline.dataset.norm import mean_std

MIRROR_NEGATES = ("steer_rad", "torque")  # what changes sign when the drive is mirrored left-right


@dataclass(frozen=True)
class SequenceAugment:
    """Training-only augmentation of controller windows (each switchable in params.yaml)."""

    mirror: float = 0.5       # probability a window is mirrored (steering angle and torque negated)
    time_warp: float = 0.2    # max strength a of the monotone warp tau = k + a (T-1)/pi sin(pi k/(T-1))
    noise_std: float = 0.02   # Gaussian noise on the standardised inputs (std; 0: off)
    noise_smooth: float = 1.0  # the noise's correlation: a moving average over this many steps (1: white)

    @classmethod
    def from_params(cls, p: Mapping[str, Any] | None) -> SequenceAugment | None:
        """From params.yaml's `augment` mapping; None or `enabled: false` -> no augmentation."""
        if not p or p.get("enabled") is False:
            return None
        return cls(**{k: float(v) for k, v in p.items() if k != "enabled"})


def mirror(X: np.ndarray, Y: np.ndarray, mask: np.ndarray, inputs: Sequence[str],
           targets: Sequence[str]) -> None:
    """Negate the steering channels (MIRROR_NEGATES) of the windows in `mask`, in place."""
    for arr, names in ((X, inputs), (Y, targets)):
        for j, name in enumerate(names):
            if name in MIRROR_NEGATES:
                arr[mask, :, j] *= -1.0


def time_warp(arrays: Sequence[np.ndarray], strength: np.ndarray) -> list[np.ndarray]:
    """Resample each window [n, T, f] along time at tau_k = k + a (T-1)/pi sin(pi k/(T-1)), one a per
    window (|a| < 1 keeps tau monotone and inside [0, T-1], so the ends stay put); linear interpolation."""
    n, T = arrays[0].shape[:2]
    k = np.arange(T, dtype=np.float64)
    tau = k[None, :] + strength[:, None] * (T - 1) / np.pi * np.sin(np.pi * k / (T - 1))[None, :]
    tau = np.clip(tau, 0.0, T - 1)
    lo = np.minimum(np.floor(tau).astype(np.int64), T - 2)
    w = (tau - lo)[:, :, None].astype(np.float32)
    rows = np.arange(n)[:, None]
    return [a[rows, lo] * (1 - w) + a[rows, lo + 1] * w for a in arrays]


def smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], std: float, m: int) -> np.ndarray:
    """Gaussian noise [n, T, f] of std `std`, correlated along time: a moving average of m white draws
    (m = 1: white). A sensor's error drifts slowly; white noise of the same std on the levels would
    bury the small per-step change that carries the acceleration (its difference over L < m steps has
    std std * sqrt(2 L / m), against std * sqrt(2) for white noise)."""
    m = max(int(m), 1)
    n, T, f = shape
    e = rng.normal(0.0, 1.0, (n, T + m - 1, f))
    if m > 1:
        c = np.cumsum(np.concatenate([np.zeros((n, 1, f)), e], axis=1), axis=1)
        e = (c[:, m:] - c[:, :-m]) / np.sqrt(m)
    return (e * std).astype(np.float32)


class SequenceBatches:
    """Mini-batches (x standardised float32 [B, T, n_in], y raw float32 [B, T, n_out]) of windows.

    `X`, `Y` are physical-unit arrays [n, T, f]; `norm` the training statistics (norm.json);
    `indices` the windows this iterator draws from (e.g. the training part of a time-block split)."""

    def __init__(self, X: np.ndarray, Y: np.ndarray, norm: Mapping[str, Any], indices: np.ndarray, *,
                 inputs: Sequence[str], targets: Sequence[str], batch_size: int, seed: int = 0,
                 shuffle: bool = True, augment: SequenceAugment | None = None) -> None:
        self.X, self.Y, self.indices = X, Y, np.asarray(indices, dtype=np.int64)
        self.inputs, self.targets = list(inputs), list(targets)
        mean, std = mean_std(norm, "inputs")
        self.mean, self.std = mean.astype(np.float32), std.astype(np.float32)
        self.batch_size, self.seed, self.shuffle, self.augment = int(batch_size), seed, shuffle, augment

    def __len__(self) -> int:
        return len(self.indices)

    def epoch(self, epoch: int = 0) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """The batches of one epoch; a pure function of (seed, epoch)."""
        rng = np.random.default_rng([self.seed, epoch])
        order = rng.permutation(self.indices) if self.shuffle else self.indices
        for s in range(0, len(order), self.batch_size):
            idx = order[s:s + self.batch_size]
            x, y = self.X[idx].astype(np.float32), self.Y[idx].astype(np.float32)  # copies
            if self.augment is not None:
                x, y = self._augment(x, y, rng)
            x -= self.mean
            x /= self.std
            if self.augment is not None and self.augment.noise_std > 0:
                x += smooth_noise(rng, x.shape, self.augment.noise_std, int(self.augment.noise_smooth))
            yield torch.from_numpy(x), torch.from_numpy(y)

    def _augment(self, x: np.ndarray, y: np.ndarray, rng: np.random.Generator):
        a = self.augment
        assert a is not None
        if a.mirror > 0:
            mirror(x, y, rng.random(len(x)) < a.mirror, self.inputs, self.targets)
        if a.time_warp > 0:
            x, y = time_warp([x, y], rng.uniform(-a.time_warp, a.time_warp, len(x)))
        return x, y
