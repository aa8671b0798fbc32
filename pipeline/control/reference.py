"""The closed loop's speed reference: a virtual leader on the human's recorded time profile.

A speed reference indexed by arc length (the human's speed where the car is) is 0 m/s at the start, at
every stop and at the end of a route: a car that stands there is commanded to stand for ever, and a
controller either deadlocks or crawls. The virtual leader instead replays the human's run in TIME:
at time t it is where the human was at t (arc length s_L(t), speed v_L(t)), and the car is commanded

    v_cmd = max(v_L(t) + clip(k_gap (s_L(t) - s_car), -dv_max, dv_max), 0)

so it waits at a stop exactly as long as the human did and then moves off with it; a car that fell
behind closes the gap at up to dv_max. `hold` says when to hold the brake: the leader stands, the car is
(nearly) stopped and not more than hold_gap_m behind it. The steering side is unchanged: the trackers
still follow the path's geometry; `geometry_path` gives them a copy of the path whose speeds are floored,
so a tracker's turn-rate command keeps the path's curvature at stops (omega = v kappa carries none at
v = 0) and steering_wheel(v_path, omega) is the geometric steering angle.

Conventions: SI units, arc lengths along the path the leader was built from (the human's CG path).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from pipeline.control.path import ReferencePath


class LeaderCommand(NamedTuple):
    """One reference sample: commanded speed, the leader's arc length / speed / acceleration, hold."""

    v_cmd_mps: float
    s_leader_m: float
    v_leader_mps: float
    a_leader_mps2: float
    hold: bool


class VirtualLeader:
    """Time-indexed speed reference from the human's (t, s, v) profile; stateless, so no reset needed."""

    def __init__(self, t_s: Any, s_m: Any, speed_mps: Any, *, k_gap_per_s: float = 0.5,
                 dv_max_mps: float = 2.0, stopped_mps: float = 0.05, hold_speed_mps: float = 0.3,
                 hold_gap_m: float = 1.5, accel_window_s: float = 0.5):
        """t_s, s_m, speed_mps: the human's run (equal lengths, t_s increasing); k_gap_per_s: the gap gain
        (1/s); dv_max_mps: the most the gap term adds or takes away; stopped_mps: the leader counts as
        standing below this speed; hold_speed_mps / hold_gap_m: the car is held with the brake while the
        leader stands, the car is slower than hold_speed_mps and at most hold_gap_m behind the leader;
        accel_window_s: the central difference giving the leader's acceleration."""
        self.t_s = np.asarray(t_s, dtype=np.float64)
        self.s_m = np.maximum.accumulate(np.asarray(s_m, dtype=np.float64))
        self.v_mps = np.asarray(speed_mps, dtype=np.float64)
        if not (len(self.t_s) == len(self.s_m) == len(self.v_mps) >= 2):
            raise ValueError("VirtualLeader needs >= 2 samples of equal-length t, s, speed")
        self.k_gap, self.dv_max = float(k_gap_per_s), float(dv_max_mps)
        self.stopped, self.hold_speed, self.hold_gap = float(stopped_mps), float(hold_speed_mps), \
            float(hold_gap_m)
        self.half_window = 0.5 * float(accel_window_s)

    @classmethod
    def from_path(cls, path: ReferencePath, **kw: Any) -> VirtualLeader:
        """The leader of a ReferencePath (its t_s, s_m, speed_mps)."""
        return cls(path.t_s, path.s_m, path.speed_mps, **kw)

    @property
    def duration_s(self) -> float:
        """Length of the human's run in time."""
        return float(self.t_s[-1] - self.t_s[0])

    def at(self, t_s: float) -> tuple[float, float, float]:
        """(s, v, a) of the leader at time t (held at the last sample beyond the end)."""
        t = float(t_s) + float(self.t_s[0])
        s = float(np.interp(t, self.t_s, self.s_m))
        v = float(np.interp(t, self.t_s, self.v_mps))
        h = self.half_window
        a = float(np.interp(t + h, self.t_s, self.v_mps) - np.interp(t - h, self.t_s, self.v_mps)) / (2 * h)
        return s, v, a

    def command(self, t_s: float, s_car_m: float, speed_mps: float) -> LeaderCommand:
        """The speed command for a car at arc length s_car_m moving at speed_mps, t_s into the run."""
        s_l, v_l, a_l = self.at(t_s)
        gap = s_l - float(s_car_m)
        v_cmd = max(v_l + min(max(self.k_gap * gap, -self.dv_max), self.dv_max), 0.0)
        hold = v_l < self.stopped and float(speed_mps) < self.hold_speed and gap < self.hold_gap
        return LeaderCommand(0.0 if hold else v_cmd, s_l, v_l, a_l, hold)


def geometry_path(path: ReferencePath, floor_mps: float = 2.0) -> ReferencePath:
    """A copy of `path` whose speeds are at least floor_mps (arc length and curvature unchanged): what a
    tracker follows when the speed comes from the VirtualLeader, so its turn-rate command never fades with
    the human's speed at a stop."""
    return dataclasses.replace(path, speed_mps=np.maximum(path.speed_mps, float(floor_mps)))
