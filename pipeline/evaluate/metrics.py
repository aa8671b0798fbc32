"""Error metrics recomputed from prediction files (`data/predictions/...`): RMSE and MAE per target and
their mean over targets, in the targets' own units (throttle, brake [0, 1], torque [-1, 1]; m/s, rad)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl


def error_metrics(pred: pl.DataFrame, targets: Sequence[str], *, skip_s: float = 0.0) -> dict[str, Any]:
    """{"<target>": {"rmse", "mae", "n"}, ..., "mean": {"rmse", "mae"}} over rows with a recorded value.

    `skip_s` leaves out the first seconds of each causal run (`t_run_s`), e.g. one window of warm-up."""
    if skip_s > 0 and "t_run_s" in pred.columns:
        pred = pred.filter(pl.col("t_run_s") >= skip_s)
    out: dict[str, Any] = {}
    for t in targets:
        y = pred[t].cast(pl.Float64).to_numpy()
        p = pred[f"{t}_pred"].cast(pl.Float64).to_numpy()
        ok = np.isfinite(y) & np.isfinite(p)
        e = p[ok] - y[ok]
        out[t] = {"rmse": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
                  "mae": float(np.mean(np.abs(e))) if e.size else float("nan"), "n": int(e.size)}
    out["mean"] = {k: float(np.mean([out[t][k] for t in targets])) for k in ("rmse", "mae")}
    return out


def model_metrics(predictions_root: str | Path, model: str, targets: Sequence[str], *,
                  skip_s: float = 0.0) -> dict[str, Any]:
    """error_metrics over every test drive of one model (`<root>/<model>/drive=*/part.parquet`)."""
    files = sorted(Path(predictions_root, model).glob("drive=*/part.parquet"))
    if not files:
        raise FileNotFoundError(f"{Path(predictions_root, model)}: no predictions (drive=<d>/part.parquet)")
    return error_metrics(pl.concat([pl.read_parquet(f) for f in files], how="diagonal_relaxed"), targets,
                         skip_s=skip_s)
