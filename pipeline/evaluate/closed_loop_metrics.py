"""Metrics of one closed-loop run (pipeline.evaluate.closed_loop): tracking, comfort, pedal use, and the
comma-style lateral cost.

- cross-track RMS / max against the human's CG path, the largest offset from the lane centre;
- speed error RMS against the human's speed at the same arc length (a reference independent of the
  controller's own speed command);
- longitudinal / lateral jerk RMS: first difference of the body-frame CG acceleration over the step;
- pedal switches per minute (`pedal_switches`) and both_pedals_share: the share of steps with throttle and
  brake both above PEDAL_THRESHOLD;
- the comma-style cost (commaai/controls_challenge's scale): at 10 Hz, lataccel_cost = 100 x mean
  (target - actual lateral acceleration)^2, where the target is the acceleration following the human's
  path at the car's speed (v^2 kappa(s)), jerk_cost = 100 x mean (d actual / dt)^2, comma_cost =
  50 x lataccel_cost + jerk_cost;
- completed, fail_s_m / fail_t_s (None when completed), duration and distance along the route.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# a run and its route (pipeline.evaluate.closed_loop's ClosedLoopResult, Route), typed loosely here: the
# closed loop imports this module, so importing it back, even for type checking, would be a cycle
ClosedLoopResult = Route = Any

PEDAL_THRESHOLD = 0.01  # a pedal counts as pressed above this normalised value
COMMA_DT_S = 0.1  # the comma controls challenge's step
COMMA_LATACCEL_MULTIPLIER = 50.0
METRIC_NAMES: tuple[str, ...] = (
    "cross_track_rms_m", "cross_track_max_m", "lane_offset_max_m", "speed_error_rms_mps",
    "jerk_lon_rms_mps3", "jerk_lat_rms_mps3", "pedal_switches_per_min", "both_pedals_share",
    "lataccel_cost", "jerk_cost", "comma_cost", "completed", "fail_s_m", "fail_t_s", "duration_s",
    "distance_m",
)


def pedal_switches(throttle: Any, brake: Any, threshold: float = PEDAL_THRESHOLD) -> int:
    """Throttle -> brake and brake -> throttle transitions: a pedal is pressed above `threshold`; coasting
    (neither pressed) keeps the last pedal, so throttle, coast, brake counts one switch; both pressed at
    once counts as the larger one."""
    thr = np.asarray(throttle, dtype=np.float64)
    brk = np.asarray(brake, dtype=np.float64)
    state = np.where((brk > threshold) & (brk >= thr), -1, np.where(thr > threshold, 1, 0))
    active = state[state != 0]
    return int(np.count_nonzero(np.diff(active))) if len(active) > 1 else 0


def both_pedals_share(throttle: Any, brake: Any, threshold: float = PEDAL_THRESHOLD) -> float:
    """Share of steps with both pedals above `threshold`."""
    thr = np.asarray(throttle, dtype=np.float64)
    brk = np.asarray(brake, dtype=np.float64)
    return float(np.mean((thr > threshold) & (brk > threshold))) if len(thr) else math.nan


def comma_costs(speed_mps: Any, ay_mps2: Any, curvature_1pm: Any, dt_s: float) -> tuple[float, float, float]:
    """(lataccel_cost, jerk_cost, comma_cost) of a run sampled every dt_s, resampled to 10 Hz by taking
    every round(0.1 / dt_s)-th step: target v^2 kappa, actual the measured lateral acceleration."""
    step = max(int(round(COMMA_DT_S / dt_s)), 1)
    v = np.asarray(speed_mps, dtype=np.float64)[::step]
    actual = np.asarray(ay_mps2, dtype=np.float64)[::step]
    target = v * v * np.asarray(curvature_1pm, dtype=np.float64)[::step]
    if len(actual) < 2:
        return math.nan, math.nan, math.nan
    lat = 100.0 * float(np.mean((target - actual) ** 2))
    jerk = 100.0 * float(np.mean((np.diff(actual) / (step * dt_s)) ** 2))
    return lat, jerk, COMMA_LATACCEL_MULTIPLIER * lat + jerk


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if len(x) else math.nan


def closed_loop_metrics(result: ClosedLoopResult, route: Route, *,
                        pedal_threshold: float = PEDAL_THRESHOLD) -> dict[str, float | None]:
    """A run's metrics (METRIC_NAMES; see the module docstring)."""
    n = len(result.t_s)
    dt = float(result.t_s[1] - result.t_s[0]) if n > 1 else route.dt_s
    duration = n * dt
    ct = np.abs(result.cross_track_m)
    jerk_lon = np.diff(result.ax_mps2) / dt
    jerk_lat = np.diff(result.ay_mps2) / dt
    switches = pedal_switches(result.throttle, result.brake, pedal_threshold)
    lat_cost, jerk_cost, comma = comma_costs(result.speed_mps, result.ay_mps2,
                                             route.path.curvature_at(result.s_m), dt)
    return {
        "cross_track_rms_m": _rms(result.cross_track_m),
        "cross_track_max_m": float(ct.max()) if n else math.nan,
        "lane_offset_max_m": float(np.abs(result.lane_offset_m).max()) if n else math.nan,
        "speed_error_rms_mps": _rms(result.speed_mps - route.human_speed_at(result.s_m)),
        "jerk_lon_rms_mps3": _rms(jerk_lon),
        "jerk_lat_rms_mps3": _rms(jerk_lat),
        "pedal_switches_per_min": switches / (duration / 60.0) if duration > 0 else math.nan,
        "both_pedals_share": both_pedals_share(result.throttle, result.brake, pedal_threshold),
        "lataccel_cost": lat_cost,
        "jerk_cost": jerk_cost,
        "comma_cost": comma,
        "completed": 1.0 if result.completed else 0.0,
        "fail_s_m": result.fail_s_m,
        "fail_t_s": result.fail_t_s,
        "duration_s": duration,
        "distance_m": float(result.s_m[-1] - result.s_m[0]) if n else 0.0,
    }
