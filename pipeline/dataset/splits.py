"""Splits that never leak: train/test by whole drives (`split_by_drive`), and validation carved out of the
training drives by time blocks with a guard gap (never random windows, which leak: neighbouring windows of
one drive overlap). Used for the controllers' windows and the image models' frames."""

from __future__ import annotations

import fnmatch
from collections.abc import Sequence

import numpy as np

from pipeline.core.startup import lazy_import

pl = lazy_import("polars")  # on first use: select_drives only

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


def split_by_drive(
    drives: Sequence[str],
    *,
    test_drives: Sequence[str] | None = None,
    test_fraction: float | None = None,
    seed: int | None = None,
) -> tuple[list[str], list[str]]:
    """Split drive ids into (train, test), both sorted; never by window.

    Either `test_drives` (ids or fnmatch patterns such as 'rain_*'; each must match a drive) or
    `test_fraction` with an explicit `seed` (round(fraction * n) drives, at least 1 and at most n-1,
    drawn with numpy's default_rng(seed) from the sorted ids).
    """
    ids = sorted(drives)
    if len(set(ids)) != len(ids):
        dup = sorted({d for d in ids if ids.count(d) > 1})
        raise ValueError(f"duplicate drive ids {dup}")
    if (test_drives is None) == (test_fraction is None):
        raise ValueError("give exactly one of test_drives or test_fraction")
    if test_drives is not None:
        test: set[str] = set()
        for pat in test_drives:
            hit = fnmatch.filter(ids, pat)
            if not hit:
                raise ValueError(f"test drive {pat!r} matches none of the drives {ids}")
            test.update(hit)
    else:
        if seed is None:
            raise ValueError("test_fraction needs an explicit seed")
        if not 0.0 < test_fraction < 1.0:
            raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
        if len(ids) < 2:
            raise ValueError(f"cannot split {len(ids)} drive(s) into train and test")
        k = min(len(ids) - 1, max(1, round(test_fraction * len(ids))))
        pick = np.random.default_rng(seed).permutation(len(ids))[:k]
        test = {ids[i] for i in pick}
    train = [d for d in ids if d not in test]
    if not train:
        raise ValueError(f"no training drive left: every drive {ids} is in the test split")
    return train, sorted(test)


def select_drives(windows: pl.DataFrame, drives: Sequence[str]) -> pl.DataFrame:
    """The windows of the given drives."""
    return windows.filter(pl.col("drive").is_in(list(drives)))
