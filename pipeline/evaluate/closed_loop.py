"""Closed-loop evaluation: each tracker + controller pair drives the test route in the simulator.

The paper's pairs (PP+NN, MPC+NN, PP+PID, MPC+PID) are only compared open loop on recorded drives by
pipeline.control.pairs; here they actually drive. Per control step (dt_s, 50 Hz like the timelines the
nets were trained on):

1. the speed reference is a virtual leader (pipeline.control.reference.VirtualLeader): the human's run
   replayed in TIME, so the car waits at a stop as long as the human did and moves off with it; while
   the leader stands and the car has stopped behind it the loop holds the brake (HOLD_BRAKE);
   reference="arc" keeps the old arc-length speed (which deadlocks at stops);
2. the tracker (pure pursuit or MPC) gets the simulated car's TRUE pose (rear axle, the kinematic
   bicycle's reference point), its speed and steering-wheel angle, and follows the geometry of the
   simulated human's rear-axle path -> omega -> steering-wheel command steer_cmd
   (omega_to_steering_wheel, as the open-loop pairs);
3. the controller (pipeline.control.pedals) turns the commands into normalised throttle [0, 1], brake
   [0, 1], torque [-1, 1]: N2C alone gets (v_cmd, steer_cmd) as its (speed_mps, steer_rad) inputs (the
   paper's PP+NN); the PIDs (gains tuned IN CLOSED LOOP on the training routes,
   pipeline.evaluate.closed_loop_tune) get setpoints = the commands and measured = the car's speed and
   steering-wheel angle, plus the vehicle model's steady-state column torque as lateral feedforward;
   N2C + PID adds the PIDs' feedback to the net's command; the tracking N2C (PP+TN / MPC+TN,
   pipeline.control.tracking_pedals, no PID) gets the car's measured speed and steering history, the
   virtual leader's speed over its next steps (`leader_preview`) and the tracker's steering command;
4. the normalised commands are scaled to the simulator's physical inputs with the vehicle map's own
   channels (`Channel.denormalise`: brake 0..1 -> 0..150 bar, torque -1..1 -> -8..8 N m on the Kia) and
   applied to `SimVehicle` for `sim_substeps` physics steps (default 2 x 0.01 s, the human drive's rate).

A run ends within completion_margin_m (the pure pursuit look-ahead at rest + 1 m) of the route's end
(completed), at max_time_s (failed: "timeout"), when it has not advanced for stall_s while the leader
did (failed: "stalled"), or when the car's centre of gravity is more than fail_offset_m from the lane
centre (failed: "lane_departure"); a failure records the arc length and time where. Metrics
(pipeline.evaluate.closed_loop_metrics) are computed the same way for the simulated human (the
reference, cut at the same completion point), so a table can show it next to the pairs. Everything is
deterministic: same inputs and seed -> identical results (the seed drives only the optional actuator
noise).

Known limits: a net alone, fed a constant commanded speed while standing, reads it as cruising at that
speed and may answer with both pedals (the commands are the net's inputs by design); the N2C + PID pairs
close that loop with the measured state.

Conventions: ISO 8855 signs (left positive), the road's local ENU plane, SI units; arc lengths `s_m`
are along the human's centre-of-gravity path from its start.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pipeline.control.path import ReferencePath, VehicleGeometry
from pipeline.control.pedals import N2CPIDPedals, NNPedals, PIDPedals, column_torque_feedforward
from pipeline.control.pure_pursuit import omega_to_steering_wheel
from pipeline.control.reference import VirtualLeader, geometry_path
from pipeline.evaluate.closed_loop_metrics import METRIC_NAMES as METRIC_NAMES
from pipeline.evaluate.closed_loop_metrics import PEDAL_THRESHOLD as PEDAL_THRESHOLD
from pipeline.evaluate.closed_loop_metrics import closed_loop_metrics
from pipeline.evaluate.closed_loop_metrics import pedal_switches as pedal_switches
from pipeline.evaluate.closed_loop_plots import plot_paths as plot_paths
from pipeline.sim.driver import BRAKE_NOISE_FULL_PA, THROTTLE_NOISE_FULL
from pipeline.sim.road import Road, RoadTracker
from pipeline.sim.vehicle import SimVehicle, VehicleParams

DEFAULT_LANE_HALF_WIDTH_M = 1.75  # half of a 3.5 m lane, where the route has no road model
DEFAULT_TRACKER_PARAMS: dict[str, dict[str, Any]] = {
    "pp": {"k": 1.0, "lfc_m": 4.0},  # the evaluation default (params.yaml evaluate.pairs.trackers.pp)
    "mpc": {"horizon": 20, "dt_s": 0.1, "q_ey": 1.0, "q_epsi": 2.0, "r": 0.5, "r_rate": 20.0},
}
PAIRS: tuple[str, ...] = ("pp_nn", "mpc_nn", "pp_pid", "mpc_pid", "pp_nnpid", "mpc_nnpid", "pp_tn", "mpc_tn")
TRACKING_KEY = "tracking"  # the tracking N2C's metric-key name (models/<ds>/tracking.pt), pairs *_tn
END_MARGIN_M = 2.0  # the least completion margin (arc length before the reference's end)
LOOKAHEAD_MARGIN_M = 1.0  # ... and the margin beyond the tracker's look-ahead at rest (lfc_m + this)
STALL_S = 30.0  # a run that has not advanced STALL_PROGRESS_M along the route for this long has stalled
STALL_PROGRESS_M = 0.5
TIME_FACTOR, TIME_SLACK_S = 1.25, 10.0  # default time limit: 1.25 x the human's time to the end + 10 s
HOLD_BRAKE = 0.08  # normalised brake held at a standstill (the simulated human holds 12 bar of 150)


# ---------------------------------------------------------------------------------------------- route


@dataclass(frozen=True)
class ActuatorScale:
    """Normalised controller outputs -> the simulator's physical inputs, from the vehicle map's channels
    (the inverse of the timeline's normalisation, so the net's outputs mean what they meant in training)."""

    throttle_channel: Any
    brake_channel: Any
    torque_channel: Any

    @classmethod
    def from_vehicle_map(cls, vehicle_map: str | os.PathLike[str]) -> ActuatorScale:
        """From a vehicle map folder or file (its throttle, brake and steering_torque channels)."""
        from pipeline.vehicle.signal_map import load_vehicle

        ch = load_vehicle(vehicle_map).channels
        return cls(ch["throttle"], ch["brake"], ch["steering_torque"])

    def to_physical(self, throttle: float, brake: float, torque: float) -> tuple[float, float, float]:
        """(pedal fraction, brake line pressure Pa, column torque N m) of normalised commands."""
        return (float(self.throttle_channel.denormalise(throttle)),
                float(self.brake_channel.denormalise(brake)),
                float(self.torque_channel.denormalise(torque)))

    def to_normalised(self, throttle: Any, brake_pressure_pa: Any, torque_nm: Any) -> tuple[Any, Any, Any]:
        """Physical inputs -> normalised (clipped to the channel ranges, as the timeline does)."""
        return (self.throttle_channel.normalise(throttle), self.brake_channel.normalise(brake_pressure_pa),
                self.torque_channel.normalise(torque_nm))


@dataclass(frozen=True, eq=False)
class Route:
    """A route to drive and the simulated human's reference run of it, sampled every dt_s.

    Arrays (the human's, one per step): t_s, x_m / y_m / yaw_rad (centre of gravity), speed_mps,
    steer_rad (steering-wheel angle), throttle / brake / torque (normalised, as applied, noise included),
    ax_mps2 / ay_mps2 (body-frame CG acceleration). `path`: the human's CG path (metrics, progress);
    `tracker_path`: its rear-axle path (what the trackers follow). `road`: the road model (lane centre and
    width) or None, in which case the human's path stands in for the lane centre."""

    name: str
    dt_s: float
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    speed_mps: np.ndarray
    steer_rad: np.ndarray
    throttle: np.ndarray
    brake: np.ndarray
    torque: np.ndarray
    ax_mps2: np.ndarray
    ay_mps2: np.ndarray
    path: ReferencePath
    tracker_path: ReferencePath
    road: Road | None
    lane_half_width_m: float  # used where there is no road model
    vehicle: VehicleParams
    scale: ActuatorScale
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def geometry(self) -> VehicleGeometry:
        """The trackers' view of the simulated car."""
        p = self.vehicle
        return VehicleGeometry(p.wheelbase_m, p.steering_ratio, p.max_road_wheel_angle_rad)

    @property
    def length_m(self) -> float:
        """Arc length of the human's run."""
        return self.path.length_m

    def human_speed_at(self, s_m: Any) -> np.ndarray:
        """The human's speed at arc length(s) s_m (first pass; 0 m/s ... at a stop)."""
        return np.asarray(self.path.at_s(np.minimum(np.asarray(s_m, dtype=np.float64), self.length_m))[3])

    def lane_half_width_at(self, s_m: float) -> float:
        """Half the lane width at the human-path arc length s (the road's where there is one)."""
        if self.road is None:
            return self.lane_half_width_m
        x, y = self.path.at_s(s_m)[:2]
        s_road = float(self.road.project(float(x), float(y))["s_m"][0])
        i = min(max(int(s_road / self.road.ds_m), 0), len(self.road.s_m) - 1)
        return 0.5 * float(self.road.lane_width_m[i])


def rear_axle(x_m: Any, y_m: Any, yaw_rad: Any, cg_to_rear_m: float) -> tuple[Any, Any]:
    """The rear-axle centre of a CG pose (the kinematic bicycle's reference point the trackers assume)."""
    return x_m - cg_to_rear_m * np.cos(yaw_rad), y_m - cg_to_rear_m * np.sin(yaw_rad)


def route_from_truth(truth: Any, *, name: str = "route", road: Road | None = None,
                     vehicle: VehicleParams | None = None, scale: ActuatorScale | None = None,
                     dt_s: float = 0.02, lane_half_width_m: float = DEFAULT_LANE_HALF_WIDTH_M,
                     meta: Mapping[str, Any] | None = None) -> Route:
    """A Route from a simulated drive's truth table (pipeline.sim.simulate columns), decimated to dt_s.

    dt_s must be a whole multiple of the truth's step (0.01 s): the reference is then sampled exactly
    like the closed-loop runs, so rate-dependent metrics (jerk) compare like with like."""
    t = truth["t_s"].to_numpy().astype(np.float64)
    dt_truth = float(np.median(np.diff(t))) if len(t) > 1 else dt_s
    step = int(round(dt_s / dt_truth))
    if step < 1 or abs(step * dt_truth - dt_s) > 1e-9:
        raise ValueError(f"dt_s={dt_s} is not a whole multiple of the truth's step {dt_truth}")
    if scale is None:
        raise ValueError("route_from_truth needs the vehicle's actuator scale "
                         "(ActuatorScale.from_vehicle_map of the dataset's vehicle folder)")
    vehicle = vehicle or VehicleParams()

    def col(c: str) -> np.ndarray:
        return truth[c].to_numpy().astype(np.float64)[::step]

    x, y, yaw, v = col("x_m"), col("y_m"), col("yaw_rad"), col("speed_mps")
    thr, brk, tq = scale.to_normalised(col("throttle"), col("brake_pressure_pa"), col("steering_torque_nm"))
    tt = t[::step] - t[0]
    xr, yr = rear_axle(x, y, yaw, vehicle.cg_to_rear_m)
    return Route(
        name=name, dt_s=float(dt_s), t_s=tt, x_m=x, y_m=y, yaw_rad=yaw, speed_mps=v,
        steer_rad=col("steering_wheel_angle_rad"), throttle=np.asarray(thr, np.float64),
        brake=np.asarray(brk, np.float64), torque=np.asarray(tq, np.float64),
        ax_mps2=col("ax_mps2"), ay_mps2=col("ay_mps2"),
        path=ReferencePath.from_arrays(x, y, yaw, v, tt),
        tracker_path=ReferencePath.from_arrays(xr, yr, yaw, v, tt),
        road=road, lane_half_width_m=float(lane_half_width_m), vehicle=vehicle, scale=scale,
        meta=dict(meta or {}),
    )


def road_from_meta(meta: Mapping[str, Any]) -> Road:
    """Rebuild a simulated drive's road from its meta.yaml (scenario, road seed, road length), checked
    against the recorded road length."""
    from pipeline.sim.road import generate_road

    sim = meta.get("sim") or {}
    spec = meta.get("spec") or {}
    scenario = sim.get("scenario", spec.get("scenario"))
    road = generate_road(str(scenario), seed=sim.get("road_seed", spec.get("road_seed")),
                         length_m=spec.get("length_m"))
    want = sim.get("road_length_m")
    if want is not None and abs(road.length_m - float(want)) > 1e-6:
        raise ValueError(f"rebuilt road is {road.length_m} m long, meta.yaml records {want} m")
    return road


def reference_route(sim_drive_dir: str | os.PathLike[str], vehicle_map: str | os.PathLike[str], *,
                    dt_s: float = 0.02, lane_half_width_m: float = DEFAULT_LANE_HALF_WIDTH_M) -> Route:
    """The route of a simulated drive folder (meta.yaml + truth.parquet, e.g. data/sim/kia/test_01) and
    its human reference run: the road rebuilt from meta.yaml (lane centre and width), the car's constants
    and actuator scale from `vehicle_map` (the dataset's vehicle folder), as the recorder simulated it."""
    import polars as pl
    import yaml

    d = Path(sim_drive_dir)
    meta = yaml.safe_load((d / "meta.yaml").read_text(encoding="utf-8"))
    from pipeline.vehicle.signal_map import load_vehicle

    veh_map = load_vehicle(vehicle_map)
    params = VehicleParams.from_dict(veh_map.constants, ignore_unknown=True)
    ch = veh_map.channels
    scale = ActuatorScale(ch["throttle"], ch["brake"], ch["steering_torque"])
    truth = pl.read_parquet(d / "truth.parquet")
    return route_from_truth(truth, name=str(meta.get("drive", d.name)), road=road_from_meta(meta),
                            vehicle=params, scale=scale, dt_s=dt_s, lane_half_width_m=lane_half_width_m,
                            meta={"dataset": meta.get("dataset"), "drive": meta.get("drive"),
                                  "seed": meta.get("seed"), "duration_s": meta.get("duration_s"),
                                  "noise_floor_rms": meta.get("noise_floor_rms_normalised")})


class PedalController(Protocol):
    """What the closed loop needs of a controller (pipeline.control.pedals): normalised (throttle,
    brake, torque) per step; hold() is called on the steps where the loop holds the brake."""

    def reset(self) -> None: ...

    def step(self, v_cmd_mps: float, steer_cmd_rad: float, speed_mps: float, steer_rad: float,
             dt_s: float) -> tuple[float, float, float]: ...


# ------------------------------------------------------------------------------------------ the loop


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """One closed-loop run (or the human reference): per-step arrays and how it ended.

    Arrays: t_s; x_m, y_m, yaw_rad (CG); speed_mps; steer_rad (steering-wheel angle); throttle, brake,
    torque (normalised, as applied); v_cmd_mps, steer_cmd_rad (the tracker's commands; the human's own
    speed / steering for the reference); ax_mps2, ay_mps2 (body-frame CG acceleration); s_m (arc length
    along the human's path), cross_track_m (signed distance from it, + left), lane_offset_m (from the lane
    centre, + left). fail_reason: "" (completed), "lane_departure", "stalled" or "timeout"."""

    name: str
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    speed_mps: np.ndarray
    steer_rad: np.ndarray
    throttle: np.ndarray
    brake: np.ndarray
    torque: np.ndarray
    v_cmd_mps: np.ndarray
    steer_cmd_rad: np.ndarray
    ax_mps2: np.ndarray
    ay_mps2: np.ndarray
    s_m: np.ndarray
    cross_track_m: np.ndarray
    lane_offset_m: np.ndarray
    completed: bool
    fail_reason: str
    fail_s_m: float | None
    fail_t_s: float | None
    wall_time_s: float = 0.0

    @property
    def duration_s(self) -> float:
        """Simulated time of the run."""
        return float(len(self.t_s) * (self.t_s[1] - self.t_s[0])) if len(self.t_s) > 1 else 0.0


class _Progress:
    """Incremental projection of a pose on the human's CG path: (s, signed cross-track error)."""

    def __init__(self, path: ReferencePath):
        self.path, self.hint = path, 0

    def __call__(self, x: float, y: float) -> tuple[float, float]:
        i = self.path.nearest(x, y, self.hint, back_m=1.0, ahead_m=20.0)
        self.hint = i
        s, e, _ = self.path.frenet(i, x, y, 0.0)
        return s, e


def _lane_offset(route: Route) -> Callable[[float, float, float, float], tuple[float, float]]:
    """A per-step (x, y, s_path, e_path) -> (offset from the lane centre + left, half lane width) function."""
    if route.road is None:
        half = route.lane_half_width_m
        return lambda x, y, s, e: (e, half)
    tracker = RoadTracker(route.road)
    widths, ds = route.road.lane_width_m, route.road.ds_m
    n = len(widths)

    def f(x: float, y: float, s: float, e: float) -> tuple[float, float]:
        s_road, off, _, _ = tracker.project(x, y)
        return off, 0.5 * float(widths[min(max(int(s_road / ds), 0), n - 1)])

    return f


def actuator_noise(n: int, rms: Mapping[str, float] | None, dt_s: float, seed: int,
                   bandwidth_hz: float = 2.0) -> np.ndarray:
    """[n, 3] additive noise on the normalised (throttle, brake, torque) commands: the simulated driver's
    first-order Gauss-Markov model (pipeline.sim.driver.gauss_markov_noise) with per-output RMS, drawn from
    `seed`; zeros when `rms` is None or empty."""
    out = np.zeros((max(n, 0), 3))
    if not rms or n <= 0:
        return out
    from pipeline.sim.driver import gauss_markov_noise

    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence([int(seed), 0xC105ED]).spawn(3)]
    for j, name in enumerate(("throttle", "brake", "torque")):
        out[:, j] = gauss_markov_noise(n, float(rms.get(name, 0.0)), bandwidth_hz, dt_s, rngs[j])
    return out


def completion_margin_m(tracker: Any) -> float:
    """How close (arc length) to the reference's end a run counts as completed: the tracker's look-ahead
    at rest (pure pursuit's lfc_m) plus LOOKAHEAD_MARGIN_M, at least END_MARGIN_M (a look-ahead point past
    the path's end would otherwise halt the car short of it)."""
    return max(END_MARGIN_M, float(getattr(tracker, "lfc_m", 0.0)) + LOOKAHEAD_MARGIN_M)


def default_time_cap_s(route: Route, end_margin_m: float) -> float:
    """A run's default time limit: TIME_FACTOR x the human's time to the completion point + TIME_SLACK_S
    (a car that much slower than the human has failed: "timeout")."""
    done = np.flatnonzero(route.path.s_m >= route.length_m - float(end_margin_m))
    t_done = float(route.t_s[done[0]]) if len(done) else float(route.t_s[-1])
    return TIME_FACTOR * t_done + TIME_SLACK_S


def leader_preview(leader: VirtualLeader, t_s: float, s_leader_m: float, s_car_m: float, steps: Any,
                   dt_s: float) -> np.ndarray:
    """The desired speed `steps` control steps ahead (a tracking N2C's preview): the leader's speed then
    plus the gap correction of now (VirtualLeader.command's k_gap term, clipped to dv_max), at least 0."""
    corr = min(max(leader.k_gap * (float(s_leader_m) - float(s_car_m)), -leader.dv_max), leader.dv_max)
    tt = float(t_s) + float(leader.t_s[0]) + np.asarray(steps, dtype=np.float64) * float(dt_s)
    return np.maximum(np.interp(tt, leader.t_s, leader.v_mps) + corr, 0.0)


def drive_closed_loop(route: Route, *, tracker: Any, controller: PedalController,
                      vehicle: VehicleParams | None = None, dt_s: float | None = None, seed: int = 0,
                      max_time_s: float | None = None, lane_half_width_m: float | None = None,
                      fail_offset_m: float | None = None, sim_substeps: int = 2,
                      noise_rms: Mapping[str, float] | None = None, v_min_mps: float = 0.5,
                      end_margin_m: float | None = None, stall_s: float | None = STALL_S,
                      reference: str = "time", hold_brake: float = HOLD_BRAKE,
                      name: str = "run") -> ClosedLoopResult:
    """Drive `route` with one tracker + controller pair from the human's start pose; deterministic.

    tracker: a PurePursuit / MPCPathFollower (reset() and step(path, x, y, yaw, v, steer)) given the
    car's true rear-axle pose; controller: pipeline.control.pedals' NNPedals / PIDPedals / N2CPIDPedals
    (or anything with that step()). reference: "time" (default): the speed command is the VirtualLeader's
    (the human's run replayed in time, pipeline.control.reference), the tracker steers on the path's
    geometry, and while the leader stands and the car has stopped behind it the loop holds the brake at
    `hold_brake` (throttle 0; controller.hold() is called) until the human moves off; "arc": the legacy
    reference, the path's speed by arc length as the tracker reads it (deadlocks at stops).
    vehicle: the simulated car (default: the route's). dt_s: control period (default the route's, 0.02 s);
    the car is integrated in `sim_substeps` equal steps per control step. max_time_s: default
    default_time_cap_s (1.25 x the human's time to the completion point + 10 s). lane_half_width_m:
    overrides the road's lane width (default: the road's, or
    the route's where it has no road). fail_offset_m: the CG's distance from the lane centre beyond which
    the run fails (default: the half lane width, i.e. the car's centre crosses the lane line).
    noise_rms: optional actuator noise (normalised RMS per output), drawn from `seed`; pedal noise scales
    with the pedal's travel up to the simulated driver's THROTTLE_NOISE_FULL / BRAKE_NOISE_FULL_PA (none on
    a released pedal), so the meta's noise_floor_rms is the same noise the human drove with. end_margin_m: the
    run is completed this close (arc length) to the human path's end (default completion_margin_m).
    stall_s: a run that has not advanced STALL_PROGRESS_M along the route in that long (not counting
    steps where the leader stands) fails as "stalled" (None: never). A controller with `preview_steps`
    (the tracking N2C) gets `preview(leader_preview(...))` before each step: the desired speed that many
    steps ahead."""
    if reference not in ("time", "arc"):
        raise ValueError(f"reference must be 'time' or 'arc', got {reference!r}")
    dt = float(route.dt_s if dt_s is None else dt_s)
    if not dt > 0 or sim_substeps < 1:
        raise ValueError(f"need dt_s > 0 and sim_substeps >= 1, got {dt}, {sim_substeps}")
    params = vehicle or route.vehicle
    geo = VehicleGeometry(params.wheelbase_m, params.steering_ratio, params.max_road_wheel_angle_rad)
    b = params.cg_to_rear_m
    veh = SimVehicle(params, x_m=float(route.x_m[0]), y_m=float(route.y_m[0]),
                     yaw_rad=float(route.yaw_rad[0]), speed_mps=float(route.speed_mps[0]),
                     steering_wheel_angle_rad=float(route.steer_rad[0]))
    progress = _Progress(route.path)
    lane = _lane_offset(route)
    margin = completion_margin_m(tracker) if end_margin_m is None else float(end_margin_m)
    leader = VirtualLeader.from_path(route.path) if reference == "time" else None
    path = route.tracker_path if leader is None else geometry_path(route.tracker_path)
    end_s = route.length_m - margin
    horizon = float(max_time_s) if max_time_s is not None else default_time_cap_s(route, margin)
    n_max = max(int(math.floor(horizon / dt + 1e-9)), 1)
    noise = actuator_noise(n_max, noise_rms, dt, seed).tolist()
    stall_steps = None if stall_s is None else max(int(round(float(stall_s) / dt)), 1)
    s_hist: list[float] = []
    tracker.reset()
    controller.reset()
    on_hold = getattr(controller, "hold", None)
    preview_steps = getattr(controller, "preview_steps", None)  # a tracking N2C wants the leader's future
    scale = route.scale
    thr_full = THROTTLE_NOISE_FULL
    brk_full = float(scale.to_normalised(0.0, BRAKE_NOISE_FULL_PA, 0.0)[1])
    sub_dt = dt / sim_substeps
    rows: list[tuple[float, ...]] = []
    completed, reason, fail_s, fail_t = False, "timeout", None, None
    lead_hist: list[float] = []  # the leader's arc length per step (a car waiting with it has not stalled)
    t0 = time.perf_counter()
    for k in range(n_max):
        t = k * dt
        x, y, yaw, v, th = veh.x, veh.y, veh.yaw, veh.speed_mps, veh.theta
        s, e = progress(x, y)
        off, half = lane(x, y, s, e)
        if lane_half_width_m is not None:
            half = float(lane_half_width_m)
        limit = half if fail_offset_m is None else float(fail_offset_m)
        if abs(off) > limit:
            reason, fail_s, fail_t = "lane_departure", s, t
            break
        if s >= end_s:
            completed, reason = True, ""
            break
        s_hist.append(s)
        s_lead = leader.at(t)[0] if leader is not None else math.inf
        lead_hist.append(s_lead)
        if (stall_steps is not None and k >= stall_steps and s - s_hist[k - stall_steps] < STALL_PROGRESS_M
                and s_lead - lead_hist[k - stall_steps] >= STALL_PROGRESS_M):
            reason, fail_s, fail_t = "stalled", s, t
            break
        xr, yr = x - b * math.cos(yaw), y - b * math.sin(yaw)
        cmd = tracker.step(path, xr, yr, yaw, v, th)
        steer_cmd = omega_to_steering_wheel(cmd.v_cmd_mps, cmd.omega_cmd_radps, geo.wheelbase_m,
                                            geo.steering_ratio, geo.max_road_wheel_angle_rad, v_min_mps)
        hold = False
        v_cmd = cmd.v_cmd_mps
        if leader is not None:
            lead = leader.command(t, s, v)
            v_cmd, hold = lead.v_cmd_mps, lead.hold
            if preview_steps is not None:
                controller.preview(leader_preview(leader, t, lead.s_leader_m, s, preview_steps, dt))
        thr, brk, tq = controller.step(v_cmd, steer_cmd, v, th, dt)
        if hold:
            thr, brk = 0.0, max(brk, float(hold_brake))
            if on_hold is not None:
                on_hold()
        nz = noise[k]  # pedal noise grows with the pedal's travel, as the simulated driver's (none released)
        thr = min(max(thr + min(thr / thr_full, 1.0) * nz[0], 0.0), 1.0)
        brk = min(max(brk + min(brk / brk_full, 1.0) * nz[1], 0.0), 1.0)
        tq = min(max(tq + nz[2], -1.0), 1.0)
        thr_p, brk_pa, tq_nm = scale.to_physical(thr, brk, tq)
        for _ in range(sim_substeps):
            veh.step(thr_p, brk_pa, tq_nm, sub_dt)
        rows.append((t, x, y, yaw, v, th, thr, brk, tq, v_cmd, steer_cmd, veh.ax, veh.ay, s, e, off))
    else:
        x, y = veh.x, veh.y
        fail_s, fail_t = progress(x, y)[0], n_max * dt
    wall = time.perf_counter() - t0
    a = np.array(rows, dtype=np.float64).reshape(-1, 16)
    return ClosedLoopResult(
        name=name, t_s=a[:, 0], x_m=a[:, 1], y_m=a[:, 2], yaw_rad=a[:, 3], speed_mps=a[:, 4],
        steer_rad=a[:, 5], throttle=a[:, 6], brake=a[:, 7], torque=a[:, 8], v_cmd_mps=a[:, 9],
        steer_cmd_rad=a[:, 10], ax_mps2=a[:, 11], ay_mps2=a[:, 12], s_m=a[:, 13], cross_track_m=a[:, 14],
        lane_offset_m=a[:, 15], completed=completed, fail_reason=reason,
        fail_s_m=None if fail_s is None else float(fail_s),
        fail_t_s=None if fail_t is None else float(fail_t),
        wall_time_s=wall,
    )


def human_result(route: Route, end_margin_m: float | None = None) -> ClosedLoopResult:
    """The simulated human's run of the route as a ClosedLoopResult (projected like a closed-loop run),
    so closed_loop_metrics gives the reference row of the table. end_margin_m: cut the run where it first
    comes within this arc length of the path's end, as a closed-loop run completes (None: the whole run,
    standstill at the end included)."""
    progress = _Progress(route.path)
    lane = _lane_offset(route)
    se = np.array([progress(x, y) for x, y in zip(route.x_m.tolist(), route.y_m.tolist(), strict=True)])
    n = len(route.t_s)
    if end_margin_m is not None:
        done = np.flatnonzero(se[:, 0] >= route.length_m - float(end_margin_m))
        n = int(done[0]) if len(done) else n
    se = se[:n]
    xy = zip(route.x_m[:n].tolist(), route.y_m[:n].tolist(), se.tolist(), strict=True)
    off = np.array([lane(x, y, s, e)[0] for x, y, (s, e) in xy])
    return ClosedLoopResult(
        name="human", t_s=route.t_s[:n], x_m=route.x_m[:n], y_m=route.y_m[:n], yaw_rad=route.yaw_rad[:n],
        speed_mps=route.speed_mps[:n], steer_rad=route.steer_rad[:n], throttle=route.throttle[:n],
        brake=route.brake[:n], torque=route.torque[:n], v_cmd_mps=route.speed_mps[:n],
        steer_cmd_rad=route.steer_rad[:n], ax_mps2=route.ax_mps2[:n], ay_mps2=route.ay_mps2[:n],
        s_m=se[:, 0], cross_track_m=se[:, 1],
        lane_offset_m=off, completed=True, fail_reason="", fail_s_m=None, fail_t_s=None,
    )


# -------------------------------------------------------------------------------------------- run all


@dataclass(frozen=True, eq=False)
class ClosedLoopRuns:
    """run_all's output: flat metrics {"<model>.<pair>.<metric>", "pid.<pair>.<metric>",
    "pid.noise<seed>.<pair>.<metric>", "tracking.<pp|mpc>_tn.<metric>", "human.reference.<metric>"}, the
    runs by those keys, the route and the PID gains used per tracker."""

    metrics: dict[str, float | None]
    results: dict[str, ClosedLoopResult]
    route: Route
    gains: dict[str, Any]


def model_key(model: str | os.PathLike[str]) -> str:
    """Metric-key name of a model file: models/kia/lstm5-huber.pt -> "lstm5.huber"."""
    return Path(model).stem.replace("-", ".")


def _torque_full_nm(route: Route) -> float:
    return float(route.scale.to_physical(0.0, 0.0, 1.0)[2])


def pid_pedals(route: Route, gains: Mapping[str, Any], deadband: float = 0.02) -> PIDPedals:
    """The closed loop's PID controller of a route: the gains plus the route car's column-torque
    feedforward."""
    return PIDPedals(gains, deadband=deadband,
                     feedforward=column_torque_feedforward(route.vehicle, _torque_full_nm(route)))


def base_tracker_params(tracker_params: Mapping[str, Mapping[str, Any]] | None, dt_s: float
                        ) -> dict[str, dict[str, Any]]:
    """Per tracker, DEFAULT_TRACKER_PARAMS with `tracker_params` (params.yaml evaluate.pairs.trackers)
    over it, MPC's control period defaulting to the loop's: what N2C alone drives with and what the gain
    search starts from."""
    tparams = {k: dict(v) for k, v in DEFAULT_TRACKER_PARAMS.items()}
    for k, v in (tracker_params or {}).items():
        tparams[k] = dict(v)
    tparams["mpc"].setdefault("control_dt_s", dt_s)
    return tparams


def tune_gains(train_routes: Sequence[Route], trackers: Sequence[str],
               tparams: Mapping[str, Mapping[str, Any]], tune: Mapping[str, Any] | None = None, *,
               deadband: float = 0.02,
               workers: int | None = 1) -> dict[str, Any]:
    """{tracker: TunedGains}: each tracker's PID gains (and pure pursuit's look-ahead) searched in closed
    loop on `train_routes` from its parameters `tparams[tracker]` (tune: {seed, budget})."""
    from pipeline.evaluate.closed_loop_tune import tune_closed_loop_many

    if not train_routes:
        raise ValueError(f"trackers {list(trackers)} need gains or train_routes to tune them on")
    t = dict(tune or {})
    return tune_closed_loop_many(train_routes, trackers={trk: tparams[trk] for trk in trackers},
                                 drive=drive_closed_loop, seed=int(t.get("seed", 0)),
                                 budget=int(t.get("budget", 12)), deadband=deadband, workers=workers)


def tune_dataset_gains(sim_root: Path, *, vehicle_map: Path, train_drives: Sequence[str],
                       settings: Mapping[str, Any], tracker_params: Mapping[str, Mapping[str, Any]],
                       workers: int | None = 1) -> dict[str, Any]:
    """What the `closed_loop_gains@<dataset>` stage runs: tune_gains for both trackers on the TRAINING
    drives' routes (settings: closed_loop's dt_s and tune) -> {tracker: TunedGains}. A stage of its own, so
    that a retrained net does not search the gains again: they depend on the routes and the car only."""
    dt_s = float(settings["dt_s"])
    train = [reference_route(Path(sim_root) / d, vehicle_map, dt_s=dt_s) for d in sorted(train_drives)]
    return tune_gains(train, ("mpc", "pp"), base_tracker_params(tracker_params, dt_s), settings.get("tune"),
                      workers=workers)


def run_all(sim_drive_dir: str | os.PathLike[str] | Route, models: Mapping[str, Any] | Sequence[Any] = (),
            train_routes: Sequence[Route] = (), *, vehicle_map: str | os.PathLike[str] | None = None,
            gains: Mapping[str, Mapping[str, Any]] | None = None,
            pairs: Sequence[str] = PAIRS, tracker_params: Mapping[str, Mapping[str, Any]] | None = None,
            dt_s: float = 0.02, seed: int = 0, max_time_s: float | None = None,
            fail_offset_m: float | None = None, noise_rms: Mapping[str, float] | None = None,
            noise_seeds: Sequence[int] = (), stall_s: float | None = STALL_S, deadband: float = 0.02,
            tune: Mapping[str, Any] | None = None, tracking: Any = None,
            progress: Callable[[str, ClosedLoopResult], None] | None = None,
            workers: int | None = 1) -> ClosedLoopRuns:
    """Every pair on the route of a simulated drive (or a Route), plus the human reference.

    vehicle_map: the dataset's vehicle folder (needed for a drive folder; a Route carries its vehicle).
    models: {key: model path / LoadedModel / N2CController} or a list of paths (keys by model_key), each
    driving the *_nn pairs (N2C alone) and the *_nnpid pairs (N2C feedforward + PID feedback); the *_pid
    and *_nnpid pairs use `gains` {"pp": ..., "mpc": ...} or, where missing, gains tuned here IN CLOSED
    LOOP on `train_routes` (pipeline.evaluate.closed_loop_tune.tune_closed_loop; `tune`: its seed, budget).
    tracker_params: per tracker ("pp", "mpc") constructor overrides (default DEFAULT_TRACKER_PARAMS): what
    the N2C-alone pairs drive with (the paper's); the PID and N2C + PID pairs use the tuned tracker
    parameters (TunedGains.tracker_params: pure pursuit's look-ahead is searched with the gains).
    tracking: the tracking N2C (a model path / LoadedModel of net "tracking") driving the *_tn pairs with
    the N2C-alone tracker parameters and no PID (None: those pairs are left out);
    max_time_s bounds each run's simulated time; noise_rms: actuator noise on every run (None: none);
    noise_seeds: each *_pid pair again with noise at the route's noise floor (meta noise_floor_rms, else
    noise_rms) per seed; the other options go to drive_closed_loop. progress(key, result) after each run.
    workers: runs (and tuning candidates) driven at a time in forked processes (None: every CPU); each run
    is a pure function of its pair, model and seed, so the metrics do not depend on it."""
    from pipeline.control.pairs import make_tracker
    from pipeline.core.fork_pool import fork_map

    if isinstance(sim_drive_dir, Route):
        route = sim_drive_dir
    elif vehicle_map is None:
        raise ValueError(f"{sim_drive_dir}: run_all on a drive folder needs the dataset's vehicle_map")
    else:
        route = reference_route(sim_drive_dir, vehicle_map, dt_s=dt_s)
    unknown = sorted(set(pairs) - set(PAIRS))
    if unknown:
        raise ValueError(f"unknown pairs {unknown}; known: {', '.join(PAIRS)}")
    tparams = base_tracker_params(tracker_params, dt_s)
    geo = route.geometry
    model_map = dict(models) if isinstance(models, Mapping) else {model_key(m): m for m in models}
    used_gains: dict[str, Any] = dict(gains or {})
    metrics: dict[str, float | None] = {}
    results: dict[str, ClosedLoopResult] = {}

    def record(key: str, res: ClosedLoopResult) -> None:
        results[key] = res
        for name, val in closed_loop_metrics(res, route).items():
            metrics[f"{key}.{name}"] = val
        if progress is not None:
            progress(key, res)

    trackers = sorted({p.split("_")[0] for p in pairs if p.split("_")[1] in ("pid", "nnpid")})
    untuned = [trk for trk in trackers if trk not in used_gains]
    if untuned:
        used_gains |= tune_gains(train_routes, untuned, tparams, tune, deadband=deadband, workers=workers)
    # the PID pairs and N2C + PID drive with the tuned tracker parameters; N2C alone with the paper's
    pid_tparams = {trk: dict(getattr(used_gains.get(trk), "tracker_params", None) or tparams[trk])
                   for trk in tparams}
    pid_tparams["mpc"].setdefault("control_dt_s", dt_s)
    margin = max(completion_margin_m(make_tracker("pp", geo, p)) for p in (tparams["pp"], pid_tparams["pp"]))
    record("human.reference", human_result(route, margin))
    common = {"dt_s": dt_s, "seed": seed, "max_time_s": max_time_s, "fail_offset_m": fail_offset_m,
              "noise_rms": noise_rms, "stall_s": stall_s, "end_margin_m": margin}
    # every run as (key, tracker, its parameters, the controller's factory, drive options)
    runs: list[tuple[str, str, Mapping[str, Any], Callable[[], PedalController], dict[str, Any]]] = []
    for pair in pairs:
        trk, kind = pair.split("_")
        if kind == "tn":
            if tracking is not None:
                from pipeline.control.tracking_pedals import TrackingPedals

                runs.append((f"{TRACKING_KEY}.{pair}", trk, tparams[trk], partial(TrackingPedals, tracking),
                             common))
            continue
        if kind == "pid":
            pid = partial(pid_pedals, route, used_gains[trk], deadband)
            runs.append((f"pid.{pair}", trk, pid_tparams[trk], pid, common))
            floor = route.meta.get("noise_floor_rms") or noise_rms
            runs += [(f"pid.noise{int(ns)}.{pair}", trk, pid_tparams[trk], pid,
                      {**common, "seed": int(ns), "noise_rms": floor}) for ns in noise_seeds]
            continue
        for mkey, model in model_map.items():
            if kind == "nn":
                runs.append((f"{mkey}.{pair}", trk, tparams[trk], partial(NNPedals, model), common))
            else:
                runs.append((f"{mkey}.{pair}", trk, pid_tparams[trk],
                             partial(N2CPIDPedals, model, used_gains[trk], deadband=deadband), common))

    def drive(run: tuple[str, str, Mapping[str, Any], Callable[[], PedalController], dict[str, Any]],
              ) -> ClosedLoopResult:
        key, trk, trk_params, controller, opts = run
        return drive_closed_loop(route, tracker=make_tracker(trk, geo, trk_params), controller=controller(),
                                 name=key, **opts)

    fork_map(drive, runs, workers, on_result=lambda run, res: record(run[0], res))
    return ClosedLoopRuns(metrics=metrics, results=results, route=route, gains=used_gains)


# ------------------------------------------------------------------------------------ the stage

RUN_COLUMNS = ("t_s", "x_m", "y_m", "yaw_rad", "speed_mps", "steer_rad", "throttle", "brake", "torque",
               "v_cmd_mps", "steer_cmd_rad", "s_m", "cross_track_m", "lane_offset_m")


def _key(run_key: str) -> str:
    """run_all's keys (lstm5.huber.pp_nn, pid.pp_pid, human.reference) -> <model>.<pair>, model as the
    file stem (lstm5-huber), so every row has the same depth."""
    *model, pair = run_key.split(".")
    return f"{'-'.join(model)}.{pair}"


ROUTE_FIGURE_PAIRS = ("pid.pp_pid", "pid.mpc_pid")  # always in the per-route figure, with the best N2C+PID


def _finite(v: Any) -> bool:
    return v is not None and not (isinstance(v, float) and math.isnan(v))


def closed_loop_dataset(sim_root: Path, models_dir: Path, out_dir: Path, *,
                        vehicle_map: Path, test_drives: Sequence[str], gains: Mapping[str, Any],
                        settings: Mapping[str, Any], tracker_params: Mapping[str, Mapping[str, Any]],
                        progress: Callable[[str, ClosedLoopResult], None] | None = None,
                        workers: int | None = 1) -> dict[str, float]:
    """What the `closed_loop@<dataset>` stage runs: the PIDs with `gains` ({tracker: TunedGains}, the
    closed_loop_gains@ stage's file), every pair and model on every test drive's route
    (`run_all`; settings["noise_seeds"]: the PID pairs again with actuator noise at the noise floor;
    models_dir/tracking.pt, when there, drives PP+TN and MPC+TN), the
    runs written as Parquet (t, pose, speed, commands, pedals) beside paths.png (every run) and route.png
    (the PID pairs and each tracker's best N2C+PID pair) -> metrics as flat keys
    `<drive>.<model>.<pair>.<metric>` (numbers only: a completed run has no fail_s_m) and the tuned gains
    as `gains.<tracker>.<longitudinal|lateral>.<kp|ki|kd>` / `gains.<tracker>.search.<cost|...>`."""
    import polars as pl
    import torch

    from pipeline.core.atomic import write_table_atomic

    # every N2C controller imports the norm helpers (and polars): once here, before the runs fork, not
    # once in every worker
    from pipeline.dataset import norm  # noqa: F401
    from pipeline.evaluate.closed_loop_plots import plot_paths, plot_route
    from pipeline.models import load

    torch.set_num_threads(1)  # a net step is a chain of tiny ops: more threads only synchronise
    dt_s = float(settings["dt_s"])
    models = {p.stem.replace("-", "."): load(p) for p in sorted(models_dir.glob("*-*.pt"))}
    tracking_file = models_dir / f"{TRACKING_KEY}.pt"  # train_tracking@'s model, where the dataset has one
    tracking = load(tracking_file) if tracking_file.is_file() else None
    metrics: dict[str, float] = {}
    for drive in sorted(test_drives):
        runs = run_all(sim_root / drive, models, vehicle_map=vehicle_map, gains=gains,
                       tracker_params=tracker_params, dt_s=dt_s, seed=int(settings["seed"]),
                       max_time_s=settings.get("max_time_s"),
                       noise_seeds=[int(s) for s in settings.get("noise_seeds") or ()],
                       tracking=tracking, progress=progress, workers=workers)
        for k, v in runs.metrics.items():
            if _finite(v):
                run_key, metric = k.rsplit(".", 1)
                metrics[f"{drive}.{_key(run_key)}.{metric}"] = float(v)
        for key, res in runs.results.items():
            cols = {c: np.asarray(getattr(res, c), dtype=np.float64) for c in RUN_COLUMNS}
            write_table_atomic(pl.DataFrame(cols).to_arrow(), out_dir / drive / f"{_key(key)}.parquet")
        plot_paths({k: r for k, r in runs.results.items() if ".noise" not in k}, runs.route,
                   out_dir / drive / "paths.png")
        chosen = {k: runs.results[k] for k in ROUTE_FIGURE_PAIRS if k in runs.results}
        for trk in ("pp", "mpc"):
            done = [(runs.metrics[f"{k}.cross_track_rms_m"], k) for k, r in runs.results.items()
                    if k.endswith(f".{trk}_nnpid") and r.completed]
            if done:
                best = min(done)[1]
                chosen[best] = runs.results[best]
        plot_route(chosen, runs.route, out_dir / drive / "route.png")
    for trk, g in gains.items():
        if hasattr(g, "as_metrics"):
            metrics |= g.as_metrics(f"gains.{trk}")
    return dict(sorted(metrics.items()))
