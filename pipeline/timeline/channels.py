"""Model features from resampled SI channels, and the normalisation statistics (fit on train only).

Features of the timeline (all on the uniform grid, NaN where unknown):
  wheel_speed_{fl,fr,rl,rr}_mps  the wheel speeds in m/s, clipped to the vehicle map's range
  speed_mps   mean of the wheel speeds in the vehicle map (the paper averages front and rear wheels);
              NaN where any of them is NaN. A map without wheel speeds may map `vehicle_speed` (m/s,
              e.g. the ABS/ESC or drive-by-wire speed report) instead: speed_mps is then that channel,
              clipped to its range. A map with both keeps the wheel mean in speed_mps and vehicle_speed
              as the extra column vehicle_speed_mps. The source is decided by the MAP, not per drive.
  steer_rad   the steering WHEEL angle in rad (not the road-wheel angle: divide by the vehicle's
              steering_ratio for that), ISO 8855 sign: positive = turning left (counter-clockwise).
              The vehicle map's scale carries any sign flip (OSCC reports the angle negated).
  throttle    accelerator pedal in [0,1]   (Channel normalise: unit over `range`)
  brake       brake pressure in [0,1]      (normalise: unit over `range`)
  torque      steering column torque in [-1,1] (normalise: symmetric, 0 stays 0)
Every channel is clipped to its `range` first (Channel.clip); the number of clipped (non-null) values
is counted. Normalisation is Channel.normalise of pipeline.vehicle.signal_map (unit: [lo,hi] -> [0,1];
symmetric: x / max(|lo|,|hi|)); a map whose range/mode cannot land in the contract range is refused.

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
from pipeline.vehicle.signal_map import VEHICLE_SPEED_CHANNEL, WHEEL_CHANNELS

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

DEFAULT_INPUTS = ("speed_mps", "steer_rad")
DEFAULT_TARGETS = ("throttle", "brake", "torque")
NORM_VERSION = 1
MIN_STD = 1e-12  # a feature with a smaller std is only centred by apply_norm (divided by 1)

# canonical channel -> (timeline column, contract range after normalisation or None)
CHANNEL_COLUMNS: dict[str, tuple[str, tuple[float, float] | None]] = {
    **{w: (f"{w}_mps", None) for w in WHEEL_CHANNELS},
    VEHICLE_SPEED_CHANNEL: ("vehicle_speed_mps", None),  # speed_mps itself in a map without wheel speeds
    "steering_wheel_angle": ("steer_rad", None),
    "throttle": ("throttle", (0.0, 1.0)),
    "brake": ("brake", (0.0, 1.0)),
    "steering_torque": ("torque", (-1.0, 1.0)),
    "yaw_rate": ("yaw_rate_radps", None),
    "accel_lon": ("accel_lon_mps2", None),
    "accel_lat": ("accel_lat_mps2", None),
    "steering_rate": ("steering_rate_radps", None),
}
CONTRACT_FEATURES = ("speed_mps", "steer_rad", "throttle", "brake", "torque",
                     *(f"{w}_mps" for w in WHEEL_CHANNELS))


def column_for(channel: str, vchannels: Mapping[str, Any] | None = None) -> str:
    """Timeline column of a canonical channel (unknown channels keep their name). Given the vehicle map,
    `vehicle_speed` of a map without wheel speeds is `speed_mps`."""
    if (channel == VEHICLE_SPEED_CHANNEL and vchannels is not None
            and speed_source(vchannels) == "vehicle_speed"):
        return "speed_mps"
    return CHANNEL_COLUMNS.get(channel, (channel, None))[0]


def speed_source(vchannels: Mapping[str, Any]) -> str:
    """Where a vehicle map's speed_mps comes from: 'wheels' (mean of the mapped wheel speeds),
    'vehicle_speed' (the channel, when no wheel speed is mapped) or 'none'."""
    if any(w in vchannels for w in WHEEL_CHANNELS):
        return "wheels"
    return "vehicle_speed" if VEHICLE_SPEED_CHANNEL in vchannels else "none"


def extra_column_units(vchannels: Mapping[str, Any]) -> dict[str, str]:
    """SI units of the timeline columns fed by non-contract channels of a vehicle map."""
    return {column_for(n, vchannels): str(c.si_unit) for n, c in vchannels.items()
            if column_for(n, vchannels) not in CONTRACT_FEATURES}


def speed_from_wheels(wheels: Sequence[np.ndarray]) -> np.ndarray:
    """Vehicle speed (m/s) as the mean of the wheel speeds; NaN where any wheel is NaN."""
    if not wheels:
        raise ValueError("speed_from_wheels needs at least one wheel speed")
    return np.mean(np.stack([np.asarray(w, dtype=np.float64) for w in wheels]), axis=0)


def channel_features(
    si_on_grid: Mapping[str, np.ndarray],
    vchannels: Mapping[str, Any],
    n_rows: int,
    count_where: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Timeline feature columns (float64, NaN = unknown) from the resampled SI channels.

    Every channel is clipped to its range (counts per column, among the `count_where` rows, e.g. the
    rows the timeline keeps); throttle/brake/steering_torque are normalised into their contract
    ranges. speed_mps is the wheel mean, or `vehicle_speed` in a map without wheel speeds
    (`speed_source`). Columns of channels that were not given are all-NaN.
    """
    cols: dict[str, np.ndarray] = {}
    clipped: dict[str, int] = {}
    for name, values in si_on_grid.items():
        ch = vchannels[name]
        col, contract = column_for(name, vchannels), CHANNEL_COLUMNS.get(name, (name, None))[1]
        v = np.asarray(values, dtype=np.float64)
        clipped[col] = ch.count_out_of_range(v if count_where is None else v[count_where])
        v = np.asarray(ch.clip(v), dtype=np.float64)
        if contract is not None:
            ends = np.asarray(ch.normalise(np.asarray(ch.range, dtype=np.float64)))
            if ends.min() < contract[0] - 1e-9 or ends.max() > contract[1] + 1e-9:
                mode = getattr(ch, "normalisation", "?")
                raise ValueError(f"channel {name}: range {list(ch.range)} with normalise {mode!r} gives "
                                 f"[{ends.min():g}, {ends.max():g}], outside the {col} contract "
                                 f"{list(contract)}")
            v = np.clip(np.asarray(ch.normalise(v), dtype=np.float64), *contract)
        cols[col] = v
    if speed_source(vchannels) != "vehicle_speed":
        wheels = [cols[f"{w}_mps"] for w in WHEEL_CHANNELS if f"{w}_mps" in cols]
        cols["speed_mps"] = speed_from_wheels(wheels) if wheels else np.full(n_rows, np.nan)
    for col in (*CONTRACT_FEATURES, *(column_for(n, vchannels) for n in vchannels)):
        cols.setdefault(col, np.full(n_rows, np.nan))  # one schema for every drive of a vehicle
    return cols, clipped


# ------------------------------------------------------------------------------------- normalisation


_STATS_CHUNK_ROWS = 1 << 18


def _stats(a: np.ndarray, names: Sequence[str]) -> dict[str, dict[str, float]]:
    """Two-pass mean / population std per feature, float64 accumulation over chunks of rows (fast on
    float32 windows without materialising a float64 copy of them)."""
    flat = np.asarray(a).reshape(-1, len(names))
    n = flat.shape[0]
    if n == 0:
        raise ValueError("cannot fit normalisation statistics on zero training windows")
    if not np.isfinite(flat).all():
        raise ValueError("training windows contain NaN/inf; windows must come from valid rows only")
    chunks = range(0, n, _STATS_CHUNK_ROWS)
    total = np.zeros(flat.shape[1])
    for i in chunks:
        total += flat[i:i + _STATS_CHUNK_ROWS].sum(axis=0, dtype=np.float64)
    mean = total / n
    sq = np.zeros(flat.shape[1])
    for i in chunks:
        c = flat[i:i + _STATS_CHUNK_ROWS].astype(np.float64)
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
        "inputs": _stats(X, inputs),
        "targets": _stats(Y, targets),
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
