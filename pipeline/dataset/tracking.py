"""Hindsight-relabelled samples for the tracking N2C (issue 22, 4c): what the human did next is taken as
what the human wanted.

A sample at timeline row t of a usable run (one segment, consecutive grid steps, finite speed, steering
and targets) is

    history: speed_mps and steer_rad at rows t + o for o in history_offsets (all <= 0, the last one 0),
    desired: speed_mps at rows t + o for o in speed_offsets and steer_rad at rows t + o for o in
             steer_offsets (all > 0): the recorded future of the same drive, i.e. where the human went,
    target:  throttle, brake, torque at row t (the command that, with what followed, produced that future).

Every offset stays inside the run, so a sample never crosses a gap or a segment change. The net's input
row is flat: [speed history, steer history, desired speed, desired steer] in physical units, each block
in offset order (`sample_matrix`); the model standardises and encodes it itself. The desired steering
has offsets of its own: in the closed loop it is the tracker's one command, held.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from pipeline.timeline.runs import usable_runs

TRACKING_INPUTS: tuple[str, ...] = ("speed_mps", "steer_rad")
TRACKING_TARGETS: tuple[str, ...] = ("throttle", "brake", "torque")


def history_offsets(steps: int, stride: int) -> list[int]:
    """The last `steps` rows every `stride`, oldest first, ending at 0 (now)."""
    if min(steps, stride) < 1:
        raise ValueError(f"history steps and stride must be >= 1, got {steps}, {stride}")
    return sorted((-np.arange(0, int(steps), int(stride))).tolist())


def future_offsets(steps: int, stride: int) -> list[int]:
    """The next `steps` rows every `stride`, ending at `steps`."""
    if min(steps, stride) < 1:
        raise ValueError(f"horizon steps and stride must be >= 1, got {steps}, {stride}")
    return sorted(np.arange(int(steps), 0, -int(stride)).tolist())


def sample_rows(starts: np.ndarray, lengths: np.ndarray, back: int, ahead: int) -> np.ndarray:
    """Rows t (int64) of the runs (start, length) with `back` rows before and `ahead` rows after t in
    the run."""
    rows = [np.arange(s + back, s + n - ahead, dtype=np.int64)
            for s, n in zip(np.asarray(starts).tolist(), np.asarray(lengths).tolist(), strict=True)
            if n > back + ahead]
    return np.concatenate(rows) if rows else np.empty(0, np.int64)


def sample_matrix(speed_mps: np.ndarray, steer_rad: np.ndarray, rows: np.ndarray,
                  history_offsets: Sequence[int], speed_offsets: Sequence[int],
                  steer_offsets: Sequence[int]) -> np.ndarray:
    """[n, 2 n_hist + n_speed + n_steer] float32 net inputs at `rows` (the module docstring's layout)."""
    def at(o: Sequence[int]) -> np.ndarray:
        return rows[:, None] + np.asarray(o, dtype=np.int64)[None, :]

    v, s = np.asarray(speed_mps, np.float64), np.asarray(steer_rad, np.float64)
    h = at(history_offsets)
    return np.concatenate([v[h], s[h], v[at(speed_offsets)], s[at(steer_offsets)]], axis=1).astype(np.float32)


def hindsight_samples(timeline: Any, *, history_offsets: Sequence[int], speed_offsets: Sequence[int],
                      steer_offsets: Sequence[int]) -> dict[str, np.ndarray]:
    """One drive's hindsight samples: {"X": [n, 2 n_hist + n_speed + n_steer] float32, "Y": [n, 3]
    float32 (throttle, brake, torque at t), "t_ns": [n] int64 (the time of row t), "row": [n] int64}."""
    import polars as pl

    cols = (*TRACKING_INPUTS, *TRACKING_TARGETS)
    starts, lengths = usable_runs(timeline, cols)
    rows = sample_rows(starts, lengths, -min(history_offsets), max([*speed_offsets, *steer_offsets]))
    a = timeline.select(pl.col(c).cast(pl.Float64) for c in cols).to_numpy()
    X = sample_matrix(a[:, 0], a[:, 1], rows, history_offsets, speed_offsets, steer_offsets)
    return {"X": X, "Y": a[rows, 2:].astype(np.float32),
            "t_ns": timeline["t_ns"].to_numpy().astype(np.int64)[rows], "row": rows}
