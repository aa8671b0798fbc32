"""The reference path a path tracker follows: the human's own recorded trajectory of one run, with its
arc length and curvature, a forward nearest-point search and look-ahead points; and the vehicle geometry
(wheelbase, steering ratio, road-wheel lock) the trackers need.

Conventions (ISO 8855, as the timeline): x_m, y_m on the local plane, yaw_rad counter-clockwise from +x,
positive curvature = left turn. The recorded pose is taken as the vehicle's reference point (rear axle for
the kinematic bicycle). Beyond the path's end look-ahead points are extrapolated straight along the last
heading at the last speed, so a tracker near the end keeps a well-defined target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

PATH_COLUMNS: tuple[str, ...] = ("x_m", "y_m", "yaw_rad", "speed_mps")


@dataclass(frozen=True)
class VehicleGeometry:
    """What the trackers need of a vehicle: wheelbase, steering ratio, road-wheel lock, steering lag."""

    wheelbase_m: float = 2.57
    steering_ratio: float = 13.7
    max_road_wheel_angle_rad: float = 0.6115
    steering_delay_s: float = 0.1  # first-order steering lag time constant (MPC's model)

    @classmethod
    def from_vehicle(cls, vehicle: Any) -> VehicleGeometry:
        """From a vehicle.signal_map.Vehicle (its `constants`); lock from max_steering_wheel_angle_rad / ratio
        where max_road_wheel_angle_rad is absent, lag defaulting to 0.1 s."""
        c = vehicle.constants
        ratio = float(c["steering_ratio"])
        lock = c.get("max_road_wheel_angle_rad")
        if lock is None:
            lock = float(c["max_steering_wheel_angle_rad"]) / ratio
        return cls(wheelbase_m=float(c["wheelbase_m"]), steering_ratio=ratio,
                   max_road_wheel_angle_rad=float(lock),
                   steering_delay_s=float(c.get("steering_delay_s", 0.1)))

    @classmethod
    def load(cls, vehicle_map: str = "dbc/kia_soul_ev") -> VehicleGeometry:
        """From a vehicle map folder or file (pipeline.vehicle.signal_map.load_vehicle)."""
        from pipeline.vehicle.signal_map import load_vehicle

        return cls.from_vehicle(load_vehicle(vehicle_map))


class LookAhead(NamedTuple):
    """A point on (or straight beyond the end of) the path, `s_m` along it."""

    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    s_m: float


def _curvature(s_m: np.ndarray, yaw_rad: np.ndarray, half_window_m: float) -> np.ndarray:
    """d(yaw)/ds by a central difference over +-half_window_m of arc length (robust to GNSS jitter and
    to the standstill points, where ds = 0)."""
    n = len(s_m)
    if n < 2 or s_m[-1] <= 0:
        return np.zeros(n)
    keep = np.r_[True, np.diff(s_m) > 0]  # np.interp wants strictly increasing abscissae
    s_k, yaw_k = s_m[keep], np.unwrap(yaw_rad)[keep]
    lo = np.maximum(s_m - half_window_m, 0.0)
    hi = np.minimum(s_m + half_window_m, s_m[-1])
    span = hi - lo
    dyaw = np.interp(hi, s_k, yaw_k) - np.interp(lo, s_k, yaw_k)
    return np.divide(dyaw, span, out=np.zeros(n), where=span > 1e-6)


@dataclass(frozen=True, eq=False)
class ReferencePath:
    """One run's trajectory: points (x, y, yaw, speed, t), cumulative arc length s_m, curvature_1pm."""

    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    speed_mps: np.ndarray
    t_s: np.ndarray
    s_m: np.ndarray
    curvature_1pm: np.ndarray

    @classmethod
    def from_arrays(cls, x_m: Any, y_m: Any, yaw_rad: Any, speed_mps: Any, t_s: Any = None, *,
                    curvature_window_m: float = 1.0, stationary_mps: float = 0.05) -> ReferencePath:
        """From equal-length arrays (finite values); t_s defaults to 0.02 s steps.

        Arc length only grows between points where the recorded speed reaches `stationary_mps`: at a
        standstill the GNSS position jitters by centimetres, which would otherwise pile up metres of
        scribbled "path" a look-ahead point could land in."""
        x, y, yaw, v = (np.asarray(a, dtype=np.float64) for a in (x_m, y_m, yaw_rad, speed_mps))
        n = len(x)
        if n < 2 or not (len(y) == len(yaw) == len(v) == n):
            raise ValueError(f"a path needs >= 2 points of equal-length x, y, yaw, speed (got {n})")
        t = np.arange(n) * 0.02 if t_s is None else np.asarray(t_s, dtype=np.float64)
        ds = np.hypot(np.diff(x), np.diff(y))
        ds[np.maximum(v[1:], v[:-1]) < stationary_mps] = 0.0
        s = np.r_[0.0, np.cumsum(ds)]
        return cls(x, y, yaw, v, t, s, _curvature(s, yaw, curvature_window_m))

    @classmethod
    def from_timeline(cls, df: Any, *, curvature_window_m: float = 1.0,
                      stationary_mps: float = 0.05) -> ReferencePath:
        """The human's trajectory of one segment/run of a timeline (rows with a null pose or speed dropped).

        `df` must hold a single segment: a tracker follows one continuous run (select it first)."""
        import polars as pl

        if "segment" in df.columns and df["segment"].drop_nulls().n_unique() > 1:
            raise ValueError("ReferencePath.from_timeline: df holds several segments; pass one run")
        d = df.select(*PATH_COLUMNS, "t_s").drop_nulls().filter(
            pl.all_horizontal(pl.col(c).cast(pl.Float64).is_finite() for c in PATH_COLUMNS))
        return cls.from_arrays(d["x_m"], d["y_m"], d["yaw_rad"], d["speed_mps"], d["t_s"],
                               curvature_window_m=curvature_window_m, stationary_mps=stationary_mps)

    def __post_init__(self) -> None:
        keep = np.r_[True, np.diff(self.s_m) > 0]  # np.interp wants strictly increasing abscissae
        object.__setattr__(self, "_strict", (self.s_m[keep], self.x_m[keep], self.y_m[keep],
                                             np.unwrap(self.yaw_rad)[keep], self.speed_mps[keep]))

    def __len__(self) -> int:
        return len(self.x_m)

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def nearest(self, x_m: float, y_m: float, hint: int = 0, *, back_m: float = 1.0,
                ahead_m: float = 20.0) -> int:
        """Index of the path point nearest (x, y) among those from `back_m` behind to `ahead_m` ahead of
        point `hint` (arc length): a loop over a drive passing the last answer as hint is O(n) and never
        jumps to a later pass of the same place."""
        hint = min(max(int(hint), 0), len(self) - 1)
        s0 = self.s_m[hint]
        lo = int(np.searchsorted(self.s_m, s0 - back_m, side="left"))
        hi = int(np.searchsorted(self.s_m, s0 + ahead_m, side="right"))
        hi = max(hi, min(hint + 2, len(self)))
        d2 = (self.x_m[lo:hi] - x_m) ** 2 + (self.y_m[lo:hi] - y_m) ** 2
        return lo + int(np.argmin(d2))

    def frenet(self, i: int, x_m: float, y_m: float, yaw_rad: float) -> tuple[float, float, float]:
        """(s_m, lateral error e_y_m (left of the path +), heading error e_psi_rad) of a pose, relative to
        the tangent at point i."""
        c, s = math.cos(self.yaw_rad[i]), math.sin(self.yaw_rad[i])
        dx, dy = x_m - self.x_m[i], y_m - self.y_m[i]
        e_psi = (yaw_rad - self.yaw_rad[i] + math.pi) % (2.0 * math.pi) - math.pi
        return float(self.s_m[i] + c * dx + s * dy), float(-s * dx + c * dy), float(e_psi)

    def at_s(self, s_m: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, yaw, speed) at arc length(s) s_m, linearly interpolated; straight on beyond the end."""
        s = np.asarray(s_m, dtype=np.float64)
        sk, xk, yk, yawk, vk = self._strict
        inside = np.minimum(s, sk[-1])
        x, y = np.interp(inside, sk, xk), np.interp(inside, sk, yk)
        yaw, v = np.interp(inside, sk, yawk), np.interp(inside, sk, vk)
        beyond = np.maximum(s - sk[-1], 0.0)
        x = x + beyond * math.cos(self.yaw_rad[-1])
        y = y + beyond * math.sin(self.yaw_rad[-1])
        return x, y, yaw, v

    def curvature_at(self, s_m: Any) -> np.ndarray:
        """Curvature (1/m) at arc length(s) s_m, interpolated; 0 beyond the end."""
        s = np.asarray(s_m, dtype=np.float64)
        k = np.interp(s, self.s_m, self.curvature_1pm)
        return np.where(s > self.s_m[-1], 0.0, k)

    def lookahead_point(self, i: int, distance_m: float) -> LookAhead:
        """The point `distance_m` of arc length ahead of point i (straight on beyond the end)."""
        s = float(self.s_m[i]) + float(distance_m)
        x, y, yaw, v = self.at_s(s)
        return LookAhead(float(x), float(y), float(yaw), float(v), s)
