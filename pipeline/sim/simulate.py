"""Closed-loop drive simulation: road + human-like driver + KIA Soul EV model -> ground-truth table.

`simulate_drive` steps driver and vehicle at dt (default 0.01 s) with plain-float arithmetic (the loop
is inherently sequential); noise is precomputed vectorised from the seed, and every column that
follows from the state (wheel speeds, road look-ups, time stamps) is computed on whole arrays after
the loop. Same inputs and seed -> byte-identical truth.

Truth columns (one row per step k, state at t_k and the controls applied over [t_k, t_k + dt)):
  t_ns int64 UTC epoch ns; t_s float64 s from drive start; x_m, y_m CG position in the road's local
  ENU plane (x east, y north); yaw_rad CCW from +x, wrapped to (-pi, pi]; speed_mps CG speed over ground;
  vx_mps, vy_mps body-frame velocity (x forward, y left); yaw_rate_radps; ax_mps2, ay_mps2 body-frame CG
  acceleration as an IMU reads it (ax includes the vy*r term, ay = vy' + r vx); wheel_speed_{fl,fr,rl,rr}_mps
  rolling speed of each wheel (no slip; outer wheels faster in turns); steering_wheel_angle_rad and
  steering_wheel_rate_radps (ISO: positive = left); road_wheel_angle_rad = steering-wheel angle / ratio;
  throttle accelerator-pedal fraction 0..1 as applied (noise included); brake_pressure_pa brake line
  pressure as applied by the driver (noise included); brake_pressure_effective_pa after the caliper lag;
  steering_torque_nm driver column torque (noise included, positive = turning left); motor_torque_nm;
  s_m arc length of the nearest centre-line point; lateral_error_m (+ = left of the lane centre);
  heading_error_rad; road_curvature_1pm; speed_limit_mps; lane_width_m; target_speed_mps (driver);
  stopped_at_stop (bool); throttle_noise, brake_pressure_noise_pa, steering_torque_noise_nm: the noise
  part of the applied controls (applied minus the driver's noise-free command).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.sim.driver import Driver, DriverStyle, gauss_markov_noise, speed_profile
from pipeline.sim.road import Road, RoadTracker, wrap_angle
from pipeline.sim.vehicle import SimVehicle, VehicleParams, wheel_speeds

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

DEFAULT_START_EPOCH_NS = 1_590_969_600_000_000_000  # 2020-06-01T00:00:00Z
END_PARK_S = 5.0  # with duration_s=None: keep recording this long after stopping at the road's end
NOISE_OUTPUTS = ("throttle", "brake_pressure_pa", "steering_torque_nm")

_LOOP_COLUMNS = (
    "x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps", "yaw_rate_radps", "steering_wheel_angle_rad",
    "steering_wheel_rate_radps", "throttle", "brake_pressure_pa", "steering_torque_nm", "s_m",
    "lateral_error_m", "_road_heading", "road_curvature_1pm", "ax_mps2", "ay_mps2", "throttle_noise",
    "brake_pressure_noise_pa", "steering_torque_noise_nm", "motor_torque_nm", "brake_pressure_effective_pa",
    "target_speed_mps", "_waiting",
)


@dataclass(frozen=True, eq=False)
class SimResult:
    """A simulated drive: ground truth at the internal rate, the exact noise floor, and metadata."""

    truth: pl.DataFrame
    noise_rms: dict[str, float]  # RMS over the drive of the noise actually applied to each output
    meta: dict[str, object]  # deterministic description of the run (no wall-clock values)
    road: Road
    wall_time_s: float  # how long the simulation took (not part of meta: it varies run to run)

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return float(self.meta["duration_s"]) / self.wall_time_s if self.wall_time_s > 0 else math.inf


def estimate_duration_s(road: Road, style: DriverStyle) -> float:
    """Rough time the driver needs for the whole road (accelerate/decelerate-limited profile + waits)."""
    v_c = speed_profile(road, style)
    s = road.s_m
    stops = np.append(road.stop_s_m, road.length_m)
    idx = np.clip(np.searchsorted(s, stops), 0, len(s) - 1)
    v_c = v_c.copy()
    v_c[idx] = 0.0
    q = v_c**2 + 2.0 * style.decel_comfort_mps2 * s
    v2 = np.minimum.accumulate(q[::-1])[::-1] - 2.0 * style.decel_comfort_mps2 * s
    a = style.accel_comfort_mps2
    v2 = np.minimum(v2, 2.0 * a * s + np.minimum.accumulate(v_c**2 - 2.0 * a * s))
    v = np.sqrt(np.maximum(v2, 0.0))
    dt = 2.0 * np.diff(s) / np.maximum(v[1:] + v[:-1], 0.2)
    return float(dt.sum() + road.stop_duration_s.sum() + style.start_wait_s)


def simulate_drive(
    road: Road,
    vehicle_params: VehicleParams | Mapping[str, object] | None = None,
    driver_style: DriverStyle | str | None = None,
    *,
    duration_s: float | None = None,
    dt_s: float = 0.01,
    seed: int = 0,
    start_epoch_ns: int = DEFAULT_START_EPOCH_NS,
) -> SimResult:
    """Drive `road` with one driver and car for `duration_s` (None: until parked at the road's end).

    `vehicle_params` may be a VehicleParams or a dict of overrides (dbc/<vehicle>.yaml `constants:`);
    `driver_style` a DriverStyle or a preset name ('calm', 'normal', 'sporty'). `seed` drives the noise.
    """
    params = (vehicle_params if isinstance(vehicle_params, VehicleParams)
              else VehicleParams.from_dict(vehicle_params))
    params = params.validated()
    if driver_style is None:
        style = DriverStyle.preset("normal")
    elif isinstance(driver_style, str):
        style = DriverStyle.preset(driver_style)
    else:
        style = driver_style.validated()
    if not 1e-4 <= dt_s <= 0.05:
        raise ValueError(f"dt_s={dt_s} outside [1e-4, 0.05] s")
    dt_ns = int(round(dt_s * 1e9))
    if abs(dt_ns - dt_s * 1e9) > 1e-3:
        raise ValueError(f"dt_s={dt_s} is not a whole number of nanoseconds")
    until_parked = duration_s is None
    if until_parked:
        horizon = 1.5 * estimate_duration_s(road, style) + 120.0
    else:
        if not duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {duration_s}")
        horizon = float(duration_s)
    n_max = int(math.floor(horizon / dt_s + 1e-9))
    if n_max < 1:
        raise ValueError(f"duration_s={duration_s} shorter than one step of {dt_s} s")

    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence([int(seed), 0x5EED]).spawn(3)]
    noise = (
        gauss_markov_noise(n_max, style.throttle_noise, style.noise_bandwidth_hz, dt_s, rngs[0]),
        gauss_markov_noise(n_max, style.brake_noise_pa, style.noise_bandwidth_hz, dt_s, rngs[1]),
        gauss_markov_noise(n_max, style.torque_noise_nm, style.noise_bandwidth_hz, dt_s, rngs[2]),
    )

    veh = SimVehicle(params, x_m=float(road.x_m[0]), y_m=float(road.y_m[0]),
                     yaw_rad=float(road.heading_rad[0]))
    tracker = RoadTracker(road)
    driver = Driver(road, style, params, dt_s, noise)
    rows: list[tuple[float, ...]] = []
    append = rows.append
    parked_since = -1.0
    n_final = len(driver.stop_line) - 1
    t0 = time.perf_counter()
    n = n_max
    for k in range(n_max):
        t = k * dt_s
        s, e, h, kap = tracker.project(veh.x, veh.y)
        thr, brk, tq = driver.step(k, t, veh, s, tracker)
        x, y, yaw, vx, vy, r, th, thd = veh.x, veh.y, veh.yaw, veh.vx, veh.vy, veh.r, veh.theta, veh.theta_dot
        veh.step(thr, brk, tq, dt_s)
        append((
            x, y, yaw, vx, vy, r, th, thd, thr, brk, tq, s, e, h, kap, veh.ax, veh.ay,
            driver.noise_throttle, driver.noise_brake_pa, driver.noise_torque_nm, veh.motor_torque,
            veh.p_brake, driver.v_target, 1.0 if driver.waiting else 0.0,
        ))
        if until_parked and driver.waiting and driver.next_stop == n_final:
            if parked_since < 0.0:
                parked_since = t
            elif t - parked_since >= END_PARK_S:
                n = k + 1
                break
    wall = time.perf_counter() - t0

    arr = np.array(rows, dtype=np.float64)
    cols = {name: arr[:, i] for i, name in enumerate(_LOOP_COLUMNS)}
    k_idx = np.arange(n, dtype=np.int64)
    delta = cols["steering_wheel_angle_rad"] / params.steering_ratio
    fl, fr, rl, rr = wheel_speeds(params, cols["vx_mps"], cols["vy_mps"], cols["yaw_rate_radps"], delta)
    si = np.clip((cols["s_m"] / road.ds_m).astype(np.int64), 0, len(road.s_m) - 1)
    truth = pl.DataFrame({
        "t_ns": np.int64(start_epoch_ns) + k_idx * np.int64(dt_ns),
        "t_s": k_idx * dt_s,
        "x_m": cols["x_m"],
        "y_m": cols["y_m"],
        "yaw_rad": wrap_angle(cols["yaw_rad"]),
        "speed_mps": np.hypot(cols["vx_mps"], cols["vy_mps"]),
        "vx_mps": cols["vx_mps"],
        "vy_mps": cols["vy_mps"],
        "yaw_rate_radps": cols["yaw_rate_radps"],
        "ax_mps2": cols["ax_mps2"],
        "ay_mps2": cols["ay_mps2"],
        "wheel_speed_fl_mps": fl,
        "wheel_speed_fr_mps": fr,
        "wheel_speed_rl_mps": rl,
        "wheel_speed_rr_mps": rr,
        "steering_wheel_angle_rad": cols["steering_wheel_angle_rad"],
        "steering_wheel_rate_radps": cols["steering_wheel_rate_radps"],
        "road_wheel_angle_rad": delta,
        "throttle": cols["throttle"],
        "brake_pressure_pa": cols["brake_pressure_pa"],
        "brake_pressure_effective_pa": cols["brake_pressure_effective_pa"],
        "steering_torque_nm": cols["steering_torque_nm"],
        "motor_torque_nm": cols["motor_torque_nm"],
        "s_m": cols["s_m"],
        "lateral_error_m": cols["lateral_error_m"],
        "heading_error_rad": wrap_angle(cols["yaw_rad"] - cols["_road_heading"]),
        "road_curvature_1pm": cols["road_curvature_1pm"],
        "speed_limit_mps": road.speed_limit_mps[si],
        "lane_width_m": road.lane_width_m[si],
        "target_speed_mps": cols["target_speed_mps"],
        "stopped_at_stop": cols["_waiting"] > 0.5,
        "throttle_noise": cols["throttle_noise"],
        "brake_pressure_noise_pa": cols["brake_pressure_noise_pa"],
        "steering_torque_noise_nm": cols["steering_torque_noise_nm"],
    })
    noise_rms = {
        "throttle": float(np.sqrt(np.mean(cols["throttle_noise"] ** 2))),
        "brake_pressure_pa": float(np.sqrt(np.mean(cols["brake_pressure_noise_pa"] ** 2))),
        "steering_torque_nm": float(np.sqrt(np.mean(cols["steering_torque_noise_nm"] ** 2))),
    }
    phi = math.exp(-2.0 * math.pi * style.noise_bandwidth_hz * dt_s)
    meta: dict[str, object] = {
        "scenario": road.scenario,
        "road_seed": road.seed,
        "road_length_m": road.length_m,
        "seed": int(seed),
        "dt_s": dt_s,
        "n_steps": n,
        "duration_s": n * dt_s,
        "start_epoch_ns": int(start_epoch_ns),
        "until_parked": until_parked,
        "end_reached": bool(driver.waiting and driver.next_stop == n_final),
        "stops_total": int(len(road.stop_s_m)),
        "stops_served": len(driver.stops_served),
        "stops_missed": driver.stops_missed,
        "distance_m": float(cols["s_m"][-1] - cols["s_m"][0]),
        "style": style.to_dict(),
        "vehicle": params.to_dict(),
        "frame": "local ENU plane of the road: x east, y north (m); yaw CCW from +x; ISO 8855 body axes",
        "noise_model": {
            "kind": "first-order Gauss-Markov per output, x_k = phi x_(k-1) + sqrt(1-phi^2) e_k",
            "phi": phi,
            "bandwidth_hz": style.noise_bandwidth_hz,
            "injected_rms": {
                "throttle": style.throttle_noise,
                "brake_pressure_pa": style.brake_noise_pa,
                "steering_torque_nm": style.torque_noise_nm,
            },
            "pedal_scaling": ("pedal noise x min(1, pedal / full), full = 0.05 throttle, "
                              "2e5 Pa brake; clipped"),
        },
    }
    return SimResult(truth=truth, noise_rms=noise_rms, meta=meta, road=road, wall_time_s=wall)
