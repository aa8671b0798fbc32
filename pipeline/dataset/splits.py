"""Validation carved out of the training drives by time blocks with a guard gap (never random windows,
which leak: neighbouring windows of one drive overlap). Used for the controllers' windows and the image
models' frames."""

from __future__ import annotations

import numpy as np

NS_PER_S = 1_000_000_000


def time_block_split(
    t_ns: np.ndarray,
    drive: np.ndarray,
    *,
    block_s: float,
    val_every: int,
    gap_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Validation carved out of training drives by time blocks, with a guard gap against leakage.

    Per drive, time is cut into blocks of `block_s` seconds from the drive's first sample (block k holds
    t0 + k*block_s <= t < t0 + (k+1)*block_s); blocks with k % val_every == val_every - 1 are validation.
    A drive too short to reach such a block gets its last block as validation. A training sample closer
    than `gap_s` (|dt| < gap_s, same drive) to any validation sample is dropped: it is in neither set.
    Samples are anything with a time: image frames (t_ns of the frame's row) or controller windows (t0_ns
    per window, gap_s = one window length, so no training window overlaps a validation window).
    Returns (train_idx, val_idx), sorted int64 positions into t_ns; the dropped ones are the rest.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    drive = np.asarray(drive).reshape(-1)
    if len(drive) != len(t_ns):
        raise ValueError(f"t_ns and drive must have equal length ({len(t_ns)} vs {len(drive)})")
    if not block_s > 0 or val_every < 2 or not gap_s >= 0:
        raise ValueError(f"need block_s > 0, val_every >= 2, gap_s >= 0; got {block_s}, {val_every}, {gap_s}")
    block_ns = int(round(block_s * NS_PER_S))
    gap_ns = int(round(gap_s * NS_PER_S))
    is_val = np.zeros(len(t_ns), dtype=bool)
    keep = np.zeros(len(t_ns), dtype=bool)
    for d in np.unique(drive):
        pos = np.flatnonzero(drive == d)
        t = t_ns[pos]
        block = (t - t.min()) // block_ns
        val = block % val_every == val_every - 1
        if not val.any():
            val = block == block.max()
        vt = np.sort(t[val])
        j = np.searchsorted(vt, t)
        prev = vt[np.maximum(j - 1, 0)]
        nxt = vt[np.minimum(j, len(vt) - 1)]
        near = np.minimum(np.abs(t - prev), np.abs(nxt - t))
        is_val[pos] = val
        keep[pos] = ~val & (near >= gap_ns)
    return np.flatnonzero(keep).astype(np.int64), np.flatnonzero(is_val).astype(np.int64)
