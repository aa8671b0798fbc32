"""Closed-loop evaluation: each tracker + controller pair drives the test route in the simulator.

The paper's pairs (PP+NN, MPC+NN, PP+PID, MPC+PID) are only compared open loop on recorded drives by
pipeline.control.pairs; here they actually drive. Per control step (dt_s, 50 Hz like the timelines the
nets were trained on):

1. the tracker (pure pursuit or MPC) gets the simulated car's TRUE pose (rear axle, the kinematic
   bicycle's reference point), its speed and steering-wheel angle, and follows the simulated human's
   trajectory of the same route (rear-axle path and speed profile) -> (v_cmd, omega) -> steering-wheel
   command steer_cmd (omega_to_steering_wheel, as the open-loop pairs);
2. the controller turns the commands into normalised throttle [0, 1], brake [0, 1], torque [-1, 1]:
   N2C gets (v_cmd, steer_cmd) as its (speed_mps, steer_rad) inputs -- the net maps (speed, steering)
   to the pedals and torque that produce them, so fed the commands it is the paper's PP+NN; the PIDs get
   setpoints = the commands and measured = the car's speed and steering-wheel angle;
3. the normalised commands are scaled to the simulator's physical inputs with the vehicle map's own
   channels (`Channel.denormalise`: brake 0..1 -> 0..150 bar, torque -1..1 -> -8..8 N m on the Kia) and
   applied to `SimVehicle` for `sim_substeps` physics steps (default 2 x 0.01 s, the human drive's rate).

A run ends at the route's end (completed), at max_time_s (failed: "timeout"), when it has not advanced
for stall_s (failed: "stalled"), or when the car's centre of gravity is more than fail_offset_m from the
lane centre (failed: "lane_departure"); a failure records the arc length and time where. Metrics are
computed the same way for the simulated human (the reference), so a table can show it next to the pairs.
Everything is deterministic: same inputs and seed -> identical results (the seed drives only the
optional actuator noise).

Known limits: the trackers take the path's speed by arc length, so a car never waits at a stop as the
human did (it rolls through, slowly); its duration is not the human's. A net fed a constant commanded
speed while standing reads it as cruising at that speed, and may answer with both pedals (see
pipeline.control.pairs: the commands are the net's inputs by design).

Conventions: ISO 8855 signs (left positive), the road's local ENU plane, SI units; arc lengths `s_m`
are along the human's centre-of-gravity path from its start.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from pipeline.control.path import ReferencePath, VehicleGeometry
from pipeline.control.pure_pursuit import omega_to_steering_wheel
from pipeline.sim.road import Road, RoadTracker
from pipeline.sim.vehicle import SimVehicle, VehicleParams

DEFAULT_LANE_HALF_WIDTH_M = 1.75  # half of a 3.5 m lane, where the route has no road model
DEFAULT_TRACKER_PARAMS: dict[str, dict[str, Any]] = {
    "pp": {"k": 1.0, "lfc_m": 4.0},  # the evaluation default (params.yaml evaluate.pairs.trackers.pp)
    "mpc": {"horizon": 20, "dt_s": 0.1, "q_ey": 1.0, "q_epsi": 2.0, "r": 0.5, "r_rate": 20.0},
}
PAIRS: tuple[str, ...] = ("pp_nn", "mpc_nn", "pp_pid", "mpc_pid")
PEDAL_THRESHOLD = 0.01  # a pedal counts as pressed above this normalised value (switch counting)
END_MARGIN_M = 2.0  # the route is completed this close to the reference's end (arc length): a tracker
#   whose speed command fades to the human's final standstill halts short of the very last point
STALL_S = 30.0  # a run that has not advanced STALL_PROGRESS_M along the route for this long has stalled
STALL_PROGRESS_M = 0.5
METRIC_NAMES: tuple[str, ...] = (
    "cross_track_rms_m", "cross_track_max_m", "lane_offset_max_m", "speed_error_rms_mps",
    "jerk_lon_rms_mps3", "jerk_lat_rms_mps3", "pedal_switches_per_min", "completed", "fail_s_m",
    "fail_t_s", "duration_s", "distance_m",
)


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
                                  "seed": meta.get("seed"), "duration_s": meta.get("duration_s")})


# ---------------------------------------------------------------------------------------- controllers


class PedalController(Protocol):
    """What the closed loop needs of a controller: normalised (throttle, brake, torque) per step."""

    def reset(self) -> None: ...

    def step(self, v_cmd_mps: float, steer_cmd_rad: float, speed_mps: float, steer_rad: float,
             dt_s: float) -> tuple[float, float, float]: ...


class NNPedals:
    """N2C behind a tracker (PP+NN / MPC+NN): the commands are the net's (speed_mps, steer_rad) inputs;
    the measured state is not used (the net was trained on measured (speed, steering) -> pedals/torque)."""

    def __init__(self, model: Any):
        """model: an N2CController, a pipeline.models LoadedModel, or a model path."""
        from pipeline.control.n2c_controller import N2CController

        self.n2c = model if isinstance(model, N2CController) else N2CController(model)
        if sorted(self.n2c.inputs) != ["speed_mps", "steer_rad"]:
            raise ValueError(f"closed loop feeds (speed_mps, steer_rad); the model takes {self.n2c.inputs}")
        try:
            self._order = [self.n2c.targets.index(t) for t in ("throttle", "brake", "torque")]
        except ValueError:
            raise ValueError(f"the model's targets {self.n2c.targets} are not throttle, brake, "
                             "torque") from None

    def reset(self) -> None:
        self.n2c.reset()

    def step(self, v_cmd_mps: float, steer_cmd_rad: float, speed_mps: float, steer_rad: float,
             dt_s: float) -> tuple[float, float, float]:
        out = self.n2c.step(speed_mps=v_cmd_mps, steer_rad=steer_cmd_rad)
        i, j, k = self._order
        return out[i], out[j], out[k]


class PIDPedals:
    """The conventional controllers (PP+PID / MPC+PID): LongitudinalPID on speed, LateralPID on the
    steering-wheel angle, setpoints = the tracker's commands, measured = the car's state."""

    def __init__(self, gains: Mapping[str, Any], *, deadband: float = 0.02):
        """gains: {"longitudinal", "lateral"} -> PIDGains / TuneResult / dict (pairs.tune_gains' output)."""
        from pipeline.control.pairs import _gains
        from pipeline.control.pid import LateralPID, LongitudinalPID

        self.lon = LongitudinalPID(_gains(gains, "longitudinal"), deadband=deadband)
        self.lat = LateralPID(_gains(gains, "lateral"))

    def reset(self) -> None:
        self.lon.reset()
        self.lat.reset()

    def step(self, v_cmd_mps: float, steer_cmd_rad: float, speed_mps: float, steer_rad: float,
             dt_s: float) -> tuple[float, float, float]:
        thr, brk = self.lon.step(v_cmd_mps, speed_mps, dt_s)
        return thr, brk, self.lat.step(steer_cmd_rad, steer_rad, dt_s)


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


def drive_closed_loop(route: Route, *, tracker: Any, controller: PedalController,
                      vehicle: VehicleParams | None = None, dt_s: float | None = None, seed: int = 0,
                      max_time_s: float | None = None, lane_half_width_m: float | None = None,
                      fail_offset_m: float | None = None, sim_substeps: int = 2,
                      noise_rms: Mapping[str, float] | None = None, v_min_mps: float = 0.5,
                      end_margin_m: float = END_MARGIN_M, stall_s: float | None = STALL_S,
                      name: str = "run") -> ClosedLoopResult:
    """Drive `route` with one tracker + controller pair from the human's start pose; deterministic.

    tracker: a PurePursuit / MPCPathFollower (reset() and step(path, x, y, yaw, v, steer)) given the
    car's true rear-axle pose; controller: NNPedals / PIDPedals (or anything with that step()). vehicle:
    the simulated car (default: the route's). dt_s: control period (default the route's, 0.02 s); the
    car is integrated in `sim_substeps` equal steps per control step. max_time_s: default 1.5 x the
    human's duration + 20 s. lane_half_width_m: overrides the road's lane width (default: the road's, or
    the route's where it has no road). fail_offset_m: the CG's distance from the lane centre beyond which
    the run fails (default: the half lane width, i.e. the car's centre crosses the lane line).
    noise_rms: optional actuator noise (normalised RMS per output), drawn from `seed`. end_margin_m: the
    run is completed this close (arc length) to the human path's end. stall_s: a run that has not advanced
    STALL_PROGRESS_M along the route in that long fails as "stalled" (None: never; the trackers follow the
    path's speed by arc length, so they do not wait at stops as the human did: a standing car is stuck)."""
    dt = float(route.dt_s if dt_s is None else dt_s)
    if not dt > 0 or sim_substeps < 1:
        raise ValueError(f"need dt_s > 0 and sim_substeps >= 1, got {dt}, {sim_substeps}")
    params = vehicle or route.vehicle
    geo = VehicleGeometry(params.wheelbase_m, params.steering_ratio, params.max_road_wheel_angle_rad)
    horizon = float(max_time_s) if max_time_s is not None else 1.5 * float(route.t_s[-1]) + 20.0
    n_max = max(int(math.floor(horizon / dt + 1e-9)), 1)
    noise = actuator_noise(n_max, noise_rms, dt, seed).tolist()
    b = params.cg_to_rear_m
    veh = SimVehicle(params, x_m=float(route.x_m[0]), y_m=float(route.y_m[0]),
                     yaw_rad=float(route.yaw_rad[0]), speed_mps=float(route.speed_mps[0]),
                     steering_wheel_angle_rad=float(route.steer_rad[0]))
    progress = _Progress(route.path)
    lane = _lane_offset(route)
    path, end_s = route.tracker_path, route.length_m - float(end_margin_m)
    stall_steps = None if stall_s is None else max(int(round(float(stall_s) / dt)), 1)
    s_hist: list[float] = []
    tracker.reset()
    controller.reset()
    scale = route.scale
    sub_dt = dt / sim_substeps
    rows: list[tuple[float, ...]] = []
    completed, reason, fail_s, fail_t = False, "timeout", None, None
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
        if stall_steps is not None and k >= stall_steps and s - s_hist[k - stall_steps] < STALL_PROGRESS_M:
            reason, fail_s, fail_t = "stalled", s, t
            break
        xr, yr = x - b * math.cos(yaw), y - b * math.sin(yaw)
        cmd = tracker.step(path, xr, yr, yaw, v, th)
        steer_cmd = omega_to_steering_wheel(cmd.v_cmd_mps, cmd.omega_cmd_radps, geo.wheelbase_m,
                                            geo.steering_ratio, geo.max_road_wheel_angle_rad, v_min_mps)
        thr, brk, tq = controller.step(cmd.v_cmd_mps, steer_cmd, v, th, dt)
        nz = noise[k]
        thr = min(max(thr + nz[0], 0.0), 1.0)
        brk = min(max(brk + nz[1], 0.0), 1.0)
        tq = min(max(tq + nz[2], -1.0), 1.0)
        thr_p, brk_pa, tq_nm = scale.to_physical(thr, brk, tq)
        for _ in range(sim_substeps):
            veh.step(thr_p, brk_pa, tq_nm, sub_dt)
        rows.append((t, x, y, yaw, v, th, thr, brk, tq, cmd.v_cmd_mps, steer_cmd, veh.ax, veh.ay, s, e, off))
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


def human_result(route: Route) -> ClosedLoopResult:
    """The simulated human's run of the route as a ClosedLoopResult (projected like a closed-loop run),
    so closed_loop_metrics gives the reference row of the table."""
    progress = _Progress(route.path)
    lane = _lane_offset(route)
    se = np.array([progress(x, y) for x, y in zip(route.x_m.tolist(), route.y_m.tolist(), strict=True)])
    off = np.array([lane(x, y, s, e)[0] for x, y, (s, e) in zip(route.x_m.tolist(), route.y_m.tolist(),
                                                                 se.tolist(), strict=True)])
    return ClosedLoopResult(
        name="human", t_s=route.t_s, x_m=route.x_m, y_m=route.y_m, yaw_rad=route.yaw_rad,
        speed_mps=route.speed_mps, steer_rad=route.steer_rad, throttle=route.throttle, brake=route.brake,
        torque=route.torque, v_cmd_mps=route.speed_mps, steer_cmd_rad=route.steer_rad,
        ax_mps2=route.ax_mps2, ay_mps2=route.ay_mps2, s_m=se[:, 0], cross_track_m=se[:, 1],
        lane_offset_m=off, completed=True, fail_reason="", fail_s_m=None, fail_t_s=None,
    )


# ------------------------------------------------------------------------------------------- metrics


def pedal_switches(throttle: Any, brake: Any, threshold: float = PEDAL_THRESHOLD) -> int:
    """Throttle -> brake and brake -> throttle transitions: a pedal is pressed above `threshold`; coasting
    (neither pressed) keeps the last pedal, so throttle, coast, brake counts one switch; both pressed at
    once counts as the larger one."""
    thr = np.asarray(throttle, dtype=np.float64)
    brk = np.asarray(brake, dtype=np.float64)
    state = np.where((brk > threshold) & (brk >= thr), -1, np.where(thr > threshold, 1, 0))
    active = state[state != 0]
    return int(np.count_nonzero(np.diff(active))) if len(active) > 1 else 0


def _rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if len(x) else math.nan


def closed_loop_metrics(result: ClosedLoopResult, route: Route, *,
                        pedal_threshold: float = PEDAL_THRESHOLD) -> dict[str, float | None]:
    """A run's metrics (METRIC_NAMES): cross-track error against the human's path (RMS, max |.|), the
    largest offset from the lane centre, speed error RMS against the human's speed at the same arc length,
    RMS longitudinal / lateral jerk (first difference of the body-frame CG acceleration over the step),
    pedal switches per minute (pedal_switches), completed (1/0), fail_s_m / fail_t_s (None if completed),
    simulated duration and distance along the route."""
    n = len(result.t_s)
    dt = float(result.t_s[1] - result.t_s[0]) if n > 1 else route.dt_s
    duration = n * dt
    ct = np.abs(result.cross_track_m)
    jerk_lon = np.diff(result.ax_mps2) / dt
    jerk_lat = np.diff(result.ay_mps2) / dt
    switches = pedal_switches(result.throttle, result.brake, pedal_threshold)
    return {
        "cross_track_rms_m": _rms(result.cross_track_m),
        "cross_track_max_m": float(ct.max()) if n else math.nan,
        "lane_offset_max_m": float(np.abs(result.lane_offset_m).max()) if n else math.nan,
        "speed_error_rms_mps": _rms(result.speed_mps - route.human_speed_at(result.s_m)),
        "jerk_lon_rms_mps3": _rms(jerk_lon),
        "jerk_lat_rms_mps3": _rms(jerk_lat),
        "pedal_switches_per_min": switches / (duration / 60.0) if duration > 0 else math.nan,
        "completed": 1.0 if result.completed else 0.0,
        "fail_s_m": result.fail_s_m,
        "fail_t_s": result.fail_t_s,
        "duration_s": duration,
        "distance_m": float(result.s_m[-1] - result.s_m[0]) if n else 0.0,
    }


# -------------------------------------------------------------------------------------------- run all


@dataclass(frozen=True, eq=False)
class ClosedLoopRuns:
    """run_all's output: flat metrics {"<model>.<pair>.<metric>", "pid.<pair>.<metric>",
    "human.reference.<metric>"}, the runs by "<model>.<pair>" / "pid.<pair>" / "human.reference", the
    route and the PID gains used per tracker."""

    metrics: dict[str, float | None]
    results: dict[str, ClosedLoopResult]
    route: Route
    gains: dict[str, Any]


def model_key(model: str | os.PathLike[str]) -> str:
    """Metric-key name of a model file: models/kia/lstm5-huber.pt -> "lstm5.huber"."""
    return Path(model).stem.replace("-", ".")


def run_all(sim_drive_dir: str | os.PathLike[str] | Route, models: Mapping[str, Any] | Sequence[Any] = (),
            train_timelines: Sequence[Any] = (), *, vehicle_map: str | os.PathLike[str] | None = None,
            gains: Mapping[str, Mapping[str, Any]] | None = None,
            pairs: Sequence[str] = PAIRS, tracker_params: Mapping[str, Mapping[str, Any]] | None = None,
            dt_s: float = 0.02, seed: int = 0, max_time_s: float | None = None,
            fail_offset_m: float | None = None, noise_rms: Mapping[str, float] | None = None,
            stall_s: float | None = STALL_S, deadband: float = 0.02,
            progress: Callable[[str, ClosedLoopResult], None] | None = None) -> ClosedLoopRuns:
    """Every pair on the route of a simulated drive (or a Route), plus the human reference.

    vehicle_map: the dataset's vehicle folder (needed for a drive folder; a Route carries its vehicle).
    models: {key: model path / LoadedModel / N2CController} or a list of paths (keys by model_key), each
    driving the *_nn pairs; the *_pid pairs use `gains` {"pp": ..., "mpc": ...} (pairs.tune_gains output
    per tracker) or, where missing, gains tuned here on `train_timelines` behind that tracker.
    tracker_params: per tracker ("pp", "mpc") constructor overrides (default DEFAULT_TRACKER_PARAMS: pure
    pursuit k = 1.0 s, lfc = 4.0 m). max_time_s bounds each run's simulated time (and so its cost);
    the other options go to drive_closed_loop. progress(key, result) is called after each run."""
    from pipeline.control.pairs import make_tracker, tune_gains

    if isinstance(sim_drive_dir, Route):
        route = sim_drive_dir
    elif vehicle_map is None:
        raise ValueError(f"{sim_drive_dir}: run_all on a drive folder needs the dataset's vehicle_map")
    else:
        route = reference_route(sim_drive_dir, vehicle_map, dt_s=dt_s)
    unknown = sorted(set(pairs) - set(PAIRS))
    if unknown:
        raise ValueError(f"unknown pairs {unknown}; known: {', '.join(PAIRS)}")
    tparams = {k: dict(v) for k, v in DEFAULT_TRACKER_PARAMS.items()}
    for k, v in (tracker_params or {}).items():
        tparams[k] = dict(v)
    tparams["mpc"].setdefault("control_dt_s", dt_s)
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

    record("human.reference", human_result(route))
    common = {"dt_s": dt_s, "seed": seed, "max_time_s": max_time_s, "fail_offset_m": fail_offset_m,
              "noise_rms": noise_rms, "stall_s": stall_s}
    for mkey, model in model_map.items():
        ctrl = NNPedals(model)
        for pair in (p for p in pairs if p.endswith("_nn")):
            trk = pair.split("_")[0]
            key = f"{mkey}.{pair}"
            record(key, drive_closed_loop(route, tracker=make_tracker(trk, geo, tparams[trk]),
                                          controller=ctrl, name=key, **common))
    for pair in (p for p in pairs if p.endswith("_pid")):
        trk = pair.split("_")[0]
        if trk not in used_gains:
            if not train_timelines:
                raise ValueError(f"pair {pair} needs gains[{trk!r}] or train_timelines to tune them on")
            tune_params = {k: v for k, v in tparams[trk].items() if k != "control_dt_s"}
            used_gains[trk] = tune_gains(train_timelines, tracker=trk, geometry=geo,
                                         tracker_params=tune_params, deadband=deadband)
        key = f"pid.{pair}"
        record(key, drive_closed_loop(route, tracker=make_tracker(trk, geo, tparams[trk]),
                                      controller=PIDPedals(used_gains[trk], deadband=deadband), name=key,
                                      **common))
    return ClosedLoopRuns(metrics=metrics, results=results, route=route, gains=used_gains)


# ----------------------------------------------------------------------------------------------- plot


def plot_paths(results: Mapping[str, ClosedLoopResult], route: Route,
               path_png: str | os.PathLike[str]) -> Path:
    """The driven paths over the human's reference (top; lane edges where the route has a road) and each
    run's cross-track error along the route (bottom); failures marked with an x where they happened.
    Written atomically (pipeline.core.atomic.write_atomic)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.core.atomic import write_atomic

    fig, (ax_p, ax_e) = plt.subplots(2, 1, figsize=(10.0, 7.5), gridspec_kw={"height_ratios": [2, 1]})
    ax_p.plot(route.x_m, route.y_m, color="0.6", lw=4.0, alpha=0.6, label="human (reference)", zorder=1)
    if route.road is not None:
        r = route.road
        sel = (r.s_m >= 0) & (r.s_m <= route.road.project(route.x_m[-1], route.y_m[-1])["s_m"][0] + 20.0)
        nx, ny = -np.sin(r.heading_rad[sel]), np.cos(r.heading_rad[sel])
        half = 0.5 * r.lane_width_m[sel]
        for sign in (-1.0, 1.0):
            ax_p.plot(r.x_m[sel] + sign * half * nx, r.y_m[sel] + sign * half * ny, color="0.3", lw=0.6,
                      ls="--", zorder=0)
    runs = [(k, r) for k, r in results.items() if not k.startswith("human")]
    cmap = plt.get_cmap("tab10" if len(runs) <= 10 else "tab20")
    for j, (key, res) in enumerate(runs):
        colour = cmap(j % cmap.N)
        ax_p.plot(res.x_m, res.y_m, lw=1.0, color=colour,
                  label=key + ("" if res.completed else f" (failed: {res.fail_reason})"))
        ax_e.plot(res.s_m, res.cross_track_m, lw=0.8, color=colour, label=key)
        if not res.completed and len(res.t_s):
            ax_p.plot(res.x_m[-1], res.y_m[-1], "x", ms=10, mew=2, color=colour)
            ax_e.plot(res.s_m[-1], res.cross_track_m[-1], "x", ms=8, mew=2, color=colour)
    ax_p.set_xlabel("x (m, east)")
    ax_p.set_ylabel("y (m, north)")
    ax_p.set_aspect("equal", adjustable="datalim")
    ax_p.set_title(f"closed loop on {route.name}: driven paths over the human's")
    ax_p.legend(fontsize=7, loc="best")
    ax_e.axhline(0.0, color="0.6", lw=1.0)
    ax_e.set_xlabel("arc length along the human's path (m)")
    ax_e.set_ylabel("cross-track error (m, + left)")
    fig.tight_layout()
    out = Path(path_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, lambda tmp: fig.savefig(tmp, format="png", dpi=110, metadata={"Software": None}))
    plt.close(fig)
    return out


# ------------------------------------------------------------------------------------ the stage

RUN_COLUMNS = ("t_s", "x_m", "y_m", "yaw_rad", "speed_mps", "steer_rad", "throttle", "brake", "torque",
               "v_cmd_mps", "steer_cmd_rad", "s_m", "cross_track_m", "lane_offset_m")


def _key(run_key: str) -> str:
    """run_all's keys (lstm5.huber.pp_nn, pid.pp_pid, human.reference) -> <model>.<pair>, model as the
    file stem (lstm5-huber), so every row has the same depth."""
    *model, pair = run_key.split(".")
    return f"{'-'.join(model)}.{pair}"


def closed_loop_dataset(sim_root: Path, models_dir: Path, timeline_root: Path, out_dir: Path, *,
                        vehicle_map: Path, train_drives: Sequence[str], test_drives: Sequence[str],
                        settings: Mapping[str, Any],
                        tracker_params: Mapping[str, Mapping[str, Any]]) -> dict[str, float]:
    """What the `closed_loop@<dataset>` stage runs: every pair and model on every test drive's route
    (`run_all`), the runs written as Parquet (t, pose, speed, commands, pedals) beside a plot of the driven
    paths -> metrics as flat keys `<drive>.<model>.<pair>.<metric>` (numbers only: a completed run has no
    fail_s_m); runs and paths.png under out_dir/<drive>/."""
    import polars as pl

    from pipeline.core.atomic import write_table_atomic
    from pipeline.models import load

    models = {p.stem.replace("-", "."): load(p) for p in sorted(models_dir.glob("*-*.pt"))}
    train = [pl.read_parquet(timeline_root / f"drive={d}" / "part.parquet") for d in train_drives]
    metrics: dict[str, float] = {}
    gains = None
    for drive in sorted(test_drives):
        runs = run_all(sim_root / drive, models, train, vehicle_map=vehicle_map, gains=gains,
                       tracker_params=tracker_params, dt_s=float(settings["dt_s"]),
                       seed=int(settings["seed"]), max_time_s=settings.get("max_time_s"))
        gains = runs.gains  # tuned once, on the training drives
        for k, v in runs.metrics.items():
            if v is not None and not (isinstance(v, float) and math.isnan(v)):
                run_key, metric = k.rsplit(".", 1)
                metrics[f"{drive}.{_key(run_key)}.{metric}"] = float(v)
        for key, res in runs.results.items():
            cols = {c: np.asarray(getattr(res, c), dtype=np.float64) for c in RUN_COLUMNS}
            write_table_atomic(pl.DataFrame(cols).to_arrow(), out_dir / drive / f"{_key(key)}.parquet")
        plot_paths(runs.results, runs.route, out_dir / drive / "paths.png")
    return dict(sorted(metrics.items()))
