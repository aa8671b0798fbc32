"""Normalisation statistics of the model features (fit on the training windows only), applied and undone.

Normalisation statistics: mean and population std (ddof=0) per input feature and per target over
every (window, timestep) element of the TRAINING windows, accumulated in float64. `apply_norm` by
default standardises inputs only: the targets are already in [0,1]/[-1,1], the range of the models'
tanh output; their statistics are stored for models that want them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.timeline.channels import DEFAULT_INPUTS, DEFAULT_TARGETS

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

NORM_VERSION = 1
MIN_STD = 1e-12  # a feature with a smaller std is only centred by apply_norm (divided by 1)


STATS_CHUNK_ROWS = 1 << 18


def feature_stats(a: np.ndarray, names: Sequence[str]) -> dict[str, dict[str, float]]:
    """Two-pass mean / population std per feature, float64 accumulation over chunks of rows (fast on
    float32 windows without materialising a float64 copy of them)."""
    flat = np.asarray(a).reshape(-1, len(names))
    n = flat.shape[0]
    if n == 0:
        raise ValueError("cannot fit normalisation statistics on zero training windows")
    if not np.isfinite(flat).all():
        raise ValueError("training windows contain NaN/inf; windows must come from valid rows only")
    chunks = range(0, n, STATS_CHUNK_ROWS)
    total = np.zeros(flat.shape[1])
    for i in chunks:
        total += flat[i:i + STATS_CHUNK_ROWS].sum(axis=0, dtype=np.float64)
    mean = total / n
    sq = np.zeros(flat.shape[1])
    for i in chunks:
        c = flat[i:i + STATS_CHUNK_ROWS].astype(np.float64)
        c -= mean
        sq += np.einsum("ij,ij->j", c, c)
    std = np.sqrt(sq / n)
    return {k: {"mean": float(m), "std": float(s)} for k, m, s in zip(names, mean, std, strict=True)}


def window_arrays(windows: pl.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """X [n, timesteps, inputs] and Y [n, timesteps, targets] float32 views of a windows table."""
    return windows["X"].to_numpy(), windows["Y"].to_numpy()


def fit_norm(
    train_windows: pl.DataFrame,
    *,
    inputs: Sequence[str] = DEFAULT_INPUTS,
    targets: Sequence[str] = DEFAULT_TARGETS,
) -> dict[str, Any]:
    """Mean/std per input feature and per target over the TRAINING windows table (JSON-serialisable).

    Also records which drives and how many windows it was fitted on, so `write_windows` can refuse
    statistics that were not fitted on the training split it writes.
    """
    X, Y = window_arrays(train_windows)
    if X.shape[-1] != len(inputs) or Y.shape[-1] != len(targets):
        raise ValueError(f"windows have {X.shape[-1]} inputs / {Y.shape[-1]} targets, names given "
                         f"{list(inputs)} / {list(targets)}")
    return {
        "version": NORM_VERSION,
        "fitted_on": {
            "split": "train",
            "drives": sorted(train_windows["drive"].unique().to_list()),
            "windows": int(X.shape[0]),
            "timesteps": int(X.shape[1]),
        },
        "inputs": feature_stats(X, inputs),
        "targets": feature_stats(Y, targets),
    }


def mean_std(norm: Mapping[str, Any], part: str) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) float64 arrays of norm[part] in feature order (a std under MIN_STD reads as 1)."""
    if part not in ("inputs", "targets"):
        raise ValueError(f"part must be 'inputs' or 'targets', got {part!r}")
    stats = norm[part]
    mean = np.array([s["mean"] for s in stats.values()], dtype=np.float64)
    std = np.array([s["std"] for s in stats.values()], dtype=np.float64)
    return mean, np.where(std < MIN_STD, 1.0, std)


def apply_norm(
    values: np.ndarray, norm: Mapping[str, Any], part: str = "inputs", *, inplace: bool = False
) -> np.ndarray:
    """Standardise the last axis of `values` ((v - mean) / std) with `norm[part]`'s statistics.

    Computed in the dtype of `values` (float32 windows stay float32, no float64 temporaries) into one
    new array, or into `values` itself with `inplace=True` (must be a writable float array).
    """
    mean, std = mean_std(norm, part)
    if values.shape[-1] != mean.size:
        raise ValueError(f"values have {values.shape[-1]} features, norm[{part!r}] has {mean.size}")
    dtype = values.dtype if np.issubdtype(values.dtype, np.floating) else np.dtype(np.float64)
    out = values if inplace else np.empty(values.shape, dtype=dtype)
    np.subtract(values, mean.astype(dtype), out=out)
    np.divide(out, std.astype(dtype), out=out)
    return out


def invert_norm(values: np.ndarray, norm: Mapping[str, Any], part: str = "targets") -> np.ndarray:
    """Undo `apply_norm`: values * std + mean (e.g. for model outputs trained on standardised targets)."""
    mean, std = mean_std(norm, part)
    return (values * std + mean).astype(values.dtype, copy=False)


def save_norm_json(norm: Mapping[str, Any], path: str | Path) -> Path:
    """Write normalisation statistics as JSON atomically (stable, byte-identical for equal input)."""
    from pipeline.core.atomic import write_text_atomic

    _check_norm(norm, str(path))
    return write_text_atomic(json.dumps(norm, indent=2) + "\n", path)


def load_norm_json(path: str | Path) -> dict[str, Any]:
    """Read and validate normalisation statistics written by `save_norm_json`."""
    norm = json.loads(Path(path).read_text(encoding="utf-8"))
    _check_norm(norm, str(path))
    return norm


def _check_norm(norm: Mapping[str, Any], where: str) -> None:
    for part in ("inputs", "targets"):
        stats = norm.get(part)
        if not isinstance(stats, Mapping) or not stats:
            raise ValueError(f"{where}: normalisation statistics lack a non-empty '{part}' mapping")
        for name, s in stats.items():
            if not (isinstance(s, Mapping) and math.isfinite(s.get("mean", math.nan))
                    and math.isfinite(s.get("std", math.nan)) and s["std"] >= 0):
                raise ValueError(f"{where}: {part}.{name} needs finite 'mean' and 'std' >= 0, got {s!r}")
