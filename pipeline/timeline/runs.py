"""The runs of a timeline a model can use: maximal stretches of one drive and segment on consecutive grid
times with finite values in the columns it reads. Windows for training and predictions are cut from them."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.timeline.resample import run_lengths

pl = lazy_import("polars")  # on first use


def usable_runs(timeline: pl.DataFrame, columns: Sequence[str],
                step_ns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(start row, length) of each maximal run of rows with one segment (and drive), consecutive grid
    times and finite `columns`: the stretches windows and predictions are taken from."""
    n = timeline.height
    if n == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    missing = [c for c in ("t_ns", "segment", *columns) if c not in timeline.columns]
    if missing:
        raise ValueError(f"timeline lacks column(s) {missing}")
    t = timeline["t_ns"].to_numpy()
    seg_s = timeline["segment"]
    valid = ~seg_s.is_null().to_numpy()
    seg = seg_s.fill_null(-1).to_numpy()
    vals = timeline.select(pl.col(c).cast(pl.Float64) for c in columns).to_numpy()  # null -> NaN
    valid &= np.isfinite(vals).all(axis=1)
    dt = np.diff(t)
    if step_ns is None:
        pos = dt[dt > 0]
        step_ns = int(pos.min()) if pos.size else 1
    new_run = np.ones(n, dtype=bool)
    new_run[1:] = (seg[1:] != seg[:-1]) | (dt != step_ns) | ~valid[:-1] | ~valid[1:]
    if "drive" in timeline.columns:
        d = timeline["drive"].cast(pl.String).fill_null("")
        new_run[1:] |= (d.shift(1) != d).fill_null(True).to_numpy()[1:]
    starts, lengths = run_lengths(np.cumsum(new_run))
    keep = valid[starts]
    return starts[keep], lengths[keep]
