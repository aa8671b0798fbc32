"""The channel contract: model features from resampled SI channels (the timeline's columns).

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
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.vehicle.signal_map import VEHICLE_SPEED_CHANNEL, WHEEL_CHANNELS

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

DEFAULT_INPUTS = ("speed_mps", "steer_rad")
DEFAULT_TARGETS = ("throttle", "brake", "torque")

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
