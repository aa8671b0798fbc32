"""Pure pursuit path tracking (the paper's Fig. 2 first block): pose, speed and path -> the commanded
twist (linear velocity v, angular velocity omega); the twist -> steering-wheel angle conversion; and
`track_recorded`, the open-loop batch over a recorded drive (the car is where the human drove it, the path
is the human's own trajectory), shared by every tracker with `reset()` / `step(...)`.

Pure pursuit: look-ahead Ld = k v + lfc_m (v the measured speed), target point Ld of arc length ahead of
the car's projection on the path, alpha its bearing from the car's heading, omega = 2 v_cmd sin(alpha) / l
with l the distance to the target (equal to Ld on the path; the arc through the target, exact on a circle)
and v_cmd the path's (human's) speed at the target point.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Protocol

import numpy as np

from pipeline.control.path import VehicleGeometry

TRACK_COLUMNS: tuple[str, ...] = ("x_m", "y_m", "yaw_rad", "speed_mps", "steer_rad")


class TrackerCommand(NamedTuple):
    """One tracker output: the commanded twist and the path index the car was matched to."""

    v_cmd_mps: float
    omega_cmd_radps: float
    index: int


class PathTracker(Protocol):
    """What `track_recorded` (and the closed-loop engine) need of a tracker."""

    def reset(self) -> None: ...

    def step(self, path: Any, x_m: float, y_m: float, yaw_rad: float, speed_mps: float,
             steer_rad: float | None = None) -> TrackerCommand: ...


def omega_to_steering_wheel(v_mps: Any, omega_radps: Any, wheelbase_m: float, steering_ratio: float,
                            max_road_wheel_angle_rad: float = math.inf, v_min_mps: float = 0.5) -> Any:
    """Twist -> steering-wheel angle (rad): delta = atan(L omega / max(v, v_min)), clipped to the road-wheel
    lock, times the steering ratio.

    Low-speed guard: below v_min the turn rate is read at v_min, so the command fades linearly to straight
    ahead as v -> 0 (omega = v kappa carries no curvature at rest) instead of jumping to lock."""
    v = np.maximum(np.asarray(v_mps, dtype=np.float64), v_min_mps)
    delta = np.arctan(wheelbase_m * np.asarray(omega_radps, dtype=np.float64) / v)
    delta = np.clip(delta, -max_road_wheel_angle_rad, max_road_wheel_angle_rad)
    out = delta * steering_ratio
    return float(out) if out.ndim == 0 else out


class PurePursuit:
    """Pure pursuit tracker; state: only the nearest-point search hint (reset() per run)."""

    def __init__(self, wheelbase_m: float = 2.57, k: float = 0.1, lfc_m: float = 2.0, *,
                 back_m: float = 1.0, ahead_m: float = 20.0):
        """k (s): look-ahead per m/s of speed; lfc_m: look-ahead at rest; back_m / ahead_m: the window of
        the nearest-point search around the last match."""
        self.wheelbase_m, self.k, self.lfc_m = float(wheelbase_m), float(k), float(lfc_m)
        self.back_m, self.ahead_m = float(back_m), float(ahead_m)
        self._hint = 0

    def reset(self) -> None:
        self._hint = 0

    def commands(self, path: Any, index: Any, x_m: Any, y_m: Any, yaw_rad: Any,
                 speed_mps: Any) -> tuple[np.ndarray, np.ndarray]:
        """(v_cmd, omega_cmd) for poses matched to path points `index` (vectorised over poses)."""
        i = np.asarray(index, dtype=np.int64)
        x, y, yaw, v = (np.asarray(a, dtype=np.float64) for a in (x_m, y_m, yaw_rad, speed_mps))
        c, s = np.cos(path.yaw_rad[i]), np.sin(path.yaw_rad[i])
        s_car = path.s_m[i] + c * (x - path.x_m[i]) + s * (y - path.y_m[i])  # projection on the tangent
        ld = self.k * np.maximum(v, 0.0) + self.lfc_m
        tx, ty, _, v_cmd = path.at_s(s_car + ld)
        dx, dy = tx - x, ty - y
        alpha = np.arctan2(dy, dx) - yaw
        dist = np.maximum(np.hypot(dx, dy), 1e-6)
        return v_cmd, 2.0 * v_cmd * np.sin(alpha) / dist

    def step(self, path: Any, x_m: float, y_m: float, yaw_rad: float, speed_mps: float,
             steer_rad: float | None = None) -> TrackerCommand:
        """One time step: match the pose to the path (forward search from the last match), command."""
        i = path.nearest(x_m, y_m, self._hint, back_m=self.back_m, ahead_m=self.ahead_m)
        self._hint = i
        v_cmd, omega = self.commands(path, i, x_m, y_m, yaw_rad, speed_mps)
        return TrackerCommand(float(v_cmd), float(omega), i)

    def track_run(self, path: Any, x_m: np.ndarray, y_m: np.ndarray, yaw_rad: np.ndarray,
                  speed_mps: np.ndarray,
                  steer_rad: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Open loop over the run the path was made from: pose j is path point j (vectorised)."""
        return self.commands(path, np.arange(len(x_m)), x_m, y_m, yaw_rad, speed_mps)


def track_recorded(timeline: Any, tracker: Any, geometry: VehicleGeometry | None = None, *,
                   runs: tuple[np.ndarray, np.ndarray] | None = None, v_min_mps: float = 0.5) -> Any:
    """Open-loop tracker commands at every recorded pose of a drive -> polars DataFrame(t_ns, segment,
    t_run_s, v_cmd_mps, omega_cmd_radps, steer_cmd_rad (steering-wheel angle)).

    One reference path (the human's own trajectory) and one tracker reset per usable run of TRACK_COLUMNS
    (pipeline.timeline.runs.usable_runs, or `runs` = (starts, lengths)); rows outside them are left out.
    A tracker with `track_run` (pure pursuit) is evaluated vectorised, any other by `step` per row."""
    import polars as pl

    from pipeline.control.path import ReferencePath
    from pipeline.timeline.runs import usable_runs

    geometry = geometry or VehicleGeometry()
    starts, lengths = runs if runs is not None else usable_runs(timeline, TRACK_COLUMNS)
    cols = timeline.select(pl.col(c).cast(pl.Float64) for c in TRACK_COLUMNS).to_numpy()
    t_ns = timeline["t_ns"].to_numpy()
    seg = timeline["segment"].to_numpy()
    parts: list[tuple[np.ndarray, ...]] = []
    for s0, n in zip(np.asarray(starts).tolist(), np.asarray(lengths).tolist(), strict=True):
        if n < 2:
            continue
        x, y, yaw, v, steer = cols[s0:s0 + n].T
        path = ReferencePath.from_arrays(x, y, yaw, v, (t_ns[s0:s0 + n] - t_ns[s0]) / 1e9)
        tracker.reset()
        if hasattr(tracker, "track_run"):
            v_cmd, omega = tracker.track_run(path, x, y, yaw, v, steer)
        else:
            out = np.array([tracker.step(path, *row)[:2] for row in cols[s0:s0 + n].tolist()])
            v_cmd, omega = out[:, 0], out[:, 1]
        parts.append((np.arange(s0, s0 + n), v_cmd, omega))
    rows = np.concatenate([p[0] for p in parts]) if parts else np.empty(0, np.int64)
    v_cmd = np.concatenate([p[1] for p in parts]) if parts else np.empty(0)
    omega = np.concatenate([p[2] for p in parts]) if parts else np.empty(0)
    run_t0 = np.concatenate([np.full(len(p[0]), t_ns[p[0][0]]) for p in parts]) if parts else np.empty(0)
    steer_cmd = omega_to_steering_wheel(v_cmd, omega, geometry.wheelbase_m, geometry.steering_ratio,
                                        geometry.max_road_wheel_angle_rad, v_min_mps)
    return pl.DataFrame({
        "t_ns": pl.Series(t_ns[rows], dtype=pl.Int64),
        "segment": pl.Series(seg[rows], dtype=pl.Int32),
        "t_run_s": pl.Series((t_ns[rows] - run_t0) / 1e9, dtype=pl.Float64),
        "v_cmd_mps": pl.Series(np.asarray(v_cmd, dtype=np.float64)),
        "omega_cmd_radps": pl.Series(np.asarray(omega, dtype=np.float64)),
        "steer_cmd_rad": pl.Series(np.atleast_1d(steer_cmd).astype(np.float64)),
    })
