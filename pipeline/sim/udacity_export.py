"""Simulated drive -> a Udacity self-driving-car export folder, in the exact layout and text format of
udacity-driving-reader's bagdump.py (the CSVs + JPEGs the real Udacity Lincoln MKZ data come as).

Streams and rates (dbw_mkz ROS driver of the Dataspeed kit): steering, throttle and brake reports at 50 Hz,
IMU 100 Hz (10 ms CAN period), GPS fix 1 Hz (1 s period), gear report 20 Hz (assumed), centre camera
20 Hz (the Challenge 2 camera rate). Each stream's timestamps are a nominal grid at its rate starting at a
random phase after the drive start, plus Gaussian jitter (std `jitter_s`, default 70 us as measured on the
real steering.csv fixture; clipped to +-0.45 period), as integer UTC epoch ns, sorted and unique. Values
are the simulator truth linearly interpolated at each timestamp (no transport latency).

Values -> report fields; with `quantise` (default) through dbw_mkz_can's CAN scalings, then float32 for
the float32 message fields, exactly as the real driver produces them:
  angle          float32(round(deg * 10) * 0.1 * pi / 180)   steering WHEEL angle, rad, + = left (REP 103)
  torque         float32(int8(round(T / 0.0625)) * 0.0625)   driver column torque, N.m, + = left
  speed          float32(round(v * 3.6 / 0.01) * 0.01 / 3.6) vehicle speed, m/s
  throttle_input float32(p), p = 0.15 + 0.65 * throttle in whole 1/65535 counts inside 0.15..0.80
                 (the sim's accelerator fraction 0..1 onto ThrottleReport's pedal range 0.15..0.80)
  brake_input    same with p = 0.15 + 0.35 * min(brake_pressure_pa / BRAKE_FULL_PEDAL_PA, 1)
                 (line pressure 0..100 bar linearly onto BrakeReport's pedal range 0.15..0.50: an assumed map;
                 the real pedal-to-pressure curve is progressive)
  gps lat, long  round(deg * 3e6) / 3e6, alt round(h / 0.25) * 0.25 (float64, dbw_mkz_can GPS1/GPS3 scaling);
                 the simulator's CG position through exact WGS84 ENU -> geodetic about `origin_lat_lon`;
                 status 0 (STATUS_FIX), service 1 (SERVICE_GPS); optional Gauss-Markov position noise
  imu ax, ay, az round(a / 0.01) * 0.01 m/s^2, REP 103 body axes (x forward, y left, z up; az = +g)
  gear_state 4 (DRIVE), gear_cmd 0 (NONE: no drive-by-wire command)
Floats are written as Python 2's str() (bagdump ran on Python 2): 12 significant digits, e.g.
0.00174532923847; integers as integers. Frames are rendered at the rear-axle pose (the camera module's
reference point: CG minus b along the heading) and written with cv2 as center/<timestamp>.jpg.
interpolated.csv follows bagdump's pandas code: time-linear interpolation of the steering and gps values
at each camera timestamp, the last value held after the last sample, 0.0 before the first.

The folder is built in a temporary sibling directory and renamed into place; the same result, arguments
and seed give byte-identical files.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.atomic import replace_dir_atomic
from pipeline.core.startup import lazy_import
from pipeline.sim.camera import CameraParams, Lighting, RoadScene
from pipeline.sim.driver import gauss_markov_noise
from pipeline.sim.simulate import SimResult
from pipeline.sim.vehicle import GRAVITY_MPS2, cg_to_rear_m
from pipeline.udacity.format import UDACITY_COLUMNS, csv_text, pandas_datetime_str, py2_float_str
from pipeline.udacity.geodesy import enu_to_geodetic

cv2 = lazy_import("cv2")  # on first use: a stage process imports this module before its work
pl = lazy_import("polars")

THROTTLE_PEDAL_RANGE = (0.15, 0.80)  # dbw_mkz_msgs ThrottleReport.msg: "Unitless, range 0.15 to 0.80"
BRAKE_PEDAL_RANGE = (0.15, 0.50)  # dbw_mkz_msgs BrakeCmd.msg CMD_PEDAL: "Unitless, range 0.15 to 0.50"
BRAKE_FULL_PEDAL_PA = 1.0e7  # assumed: 100 bar line pressure at the full-brake pedal position
ANGLE_STEP_RAD = 0.1 * math.pi / 180.0  # dbw_mkz_can SteeringReport ANGLE x 0.1 deg
TORQUE_STEP_NM = 0.0625  # TORQUE x 0.0625 N.m (int8)
SPEED_STEP_MPS = 0.01 / 3.6  # SPEED x 0.01 km/h (uint16)
PEDAL_STEPS = 65535  # pedal_input = PI / UINT16_MAX
GPS_DEG_STEPS = 3e6  # latitude = raw / 3e6 deg
GPS_ALT_STEP_M = 0.25
IMU_STEP_MPS2 = 0.01
GEAR_DRIVE, GEAR_NONE = 4, 0  # dbw_mkz_msgs/Gear
NAVSAT_STATUS_FIX, NAVSAT_SERVICE_GPS = 0, 1
# Mountain View, CA, where Udacity recorded its drives (approx.)
DEFAULT_ORIGIN_LAT_LON = (37.3995, -122.1080)
DEFAULT_JITTER_S = 7.0e-5  # std of header-stamp jitter measured on the real steering.csv fixture (50 Hz)
GPS_NOISE_TAU_S = 30.0  # correlation time of the optional GPS position noise


def _stream_times(t0: int, t1: int, hz: float, jitter_s: float, rng: np.random.Generator) -> np.ndarray:
    """Sorted unique int64 ns stamps of a periodic stream inside [t0, t1]: random phase, Gaussian jitter."""
    if not (math.isfinite(hz) and hz > 0):
        raise ValueError(f"stream rate must be a positive number of Hz, got {hz!r}")
    period = 1e9 / hz
    phase = rng.uniform(0.0, period)
    n = int((t1 - t0 - phase) // period) + 1
    if n < 1:
        return np.empty(0, dtype=np.int64)
    jit = np.clip(rng.normal(0.0, jitter_s * 1e9, n), -0.45 * period, 0.45 * period) if jitter_s > 0 else 0.0
    t = t0 + np.rint(phase + np.arange(n) * period + jit).astype(np.int64)
    t = np.unique(t)
    return t[(t >= t0) & (t <= t1)]


def _sample(truth: pl.DataFrame, t_ns: np.ndarray, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Truth columns linearly interpolated at `t_ns` (times relative to the first step, exact in float64)."""
    tt = truth["t_ns"].to_numpy()
    base = (tt - tt[0]).astype(np.float64)
    rel = (t_ns - tt[0]).astype(np.float64)
    out = {}
    for c in columns:
        v = truth[c].to_numpy().astype(np.float64)
        out[c] = np.interp(rel, base, np.unwrap(v) if c == "yaw_rad" else v)
    return out


def _steps(x: np.ndarray, step: float, lo: float, hi: float) -> np.ndarray:
    """Whole CAN counts of `step` in [lo, hi] (+ 0.0 turns rint's -0.0 into the integer 0 the bus carries)."""
    return np.clip(np.rint(x / step), lo, hi) + 0.0


def steering_fields(angle_rad: np.ndarray, torque_nm: np.ndarray, speed_mps: np.ndarray, quantise: bool
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SteeringReport angle / torque / speed as the driver publishes them (float32, CAN steps if quantise)."""
    if quantise:
        angle_rad = _steps(angle_rad, ANGLE_STEP_RAD, -32768, 32767) * ANGLE_STEP_RAD
        torque_nm = _steps(torque_nm, TORQUE_STEP_NM, -128, 127) * TORQUE_STEP_NM
        speed_mps = _steps(speed_mps, SPEED_STEP_MPS, 0, 65535) * SPEED_STEP_MPS
    return angle_rad.astype(np.float32), torque_nm.astype(np.float32), speed_mps.astype(np.float32)


def pedal_fields(fraction: np.ndarray, pedal_range: tuple[float, float], quantise: bool) -> np.ndarray:
    """A 0..1 pedal fraction -> the report's pedal_input in `pedal_range` (float32). With `quantise`, whole
    1/65535 counts between the first count >= lo and the last <= hi (so released and floored pedals stay
    inside the range instead of rounding just below 0.15)."""
    lo, hi = pedal_range
    f = np.clip(fraction, 0.0, 1.0)
    if quantise:
        c_lo, c_hi = math.ceil(lo * PEDAL_STEPS), math.floor(hi * PEDAL_STEPS)
        return (np.rint(c_lo + (c_hi - c_lo) * f) / PEDAL_STEPS).astype(np.float32)
    return (lo + (hi - lo) * f).astype(np.float32)


def brake_fraction(brake_pressure_pa: np.ndarray) -> np.ndarray:
    """The simulator's brake pressure as the 0..1 pedal fraction for brake_input (linear, 100 bar = 1)."""
    return np.clip(np.asarray(brake_pressure_pa, np.float64) / BRAKE_FULL_PEDAL_PA, 0.0, 1.0)


def _write(path: Path, text: str) -> None:
    path.write_text(text, encoding="utf-8", newline="")


def _ints(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.int64).astype(str)


def _interp_held(t: np.ndarray, ts: np.ndarray, v: np.ndarray, t_ref: int) -> np.ndarray:
    """bagdump's pandas interpolate(method='time') + fillna(0): linear inside, last value after, 0 before."""
    if ts.size == 0:
        return np.zeros(t.size)
    rel = (t - t_ref).astype(np.float64)
    out = np.interp(rel, (ts - t_ref).astype(np.float64), np.asarray(v, dtype=np.float64))
    out[t < ts[0]] = 0.0
    return out


def write_udacity_drive(
    result: SimResult,
    out_dir: str | os.PathLike[str],
    *,
    camera: CameraParams,
    lighting: Lighting | str = "sunny",
    camera_hz: float = 20.0,
    steering_hz: float = 50.0,
    pedal_hz: float = 50.0,
    imu_hz: float = 100.0,
    gear_hz: float = 20.0,
    gps_hz: float = 1.0,
    jitter_s: float = DEFAULT_JITTER_S,
    seed: int = 0,
    origin_lat_lon: tuple[float, float] = DEFAULT_ORIGIN_LAT_LON,
    origin_alt_m: float = 10.0,
    gps_noise_m: float = 0.0,
    quantise: bool = True,
    jpeg_quality: int = 90,
) -> dict[str, Any]:
    """Write `result` as a Udacity export folder `out_dir` (atomically); returns a JSON-ready summary.

    `lighting` is a Lighting or a kind ('sunny', 'overcast', 'shadows'; its scenery seed is `seed`).
    `gps_noise_m` adds first-order Gauss-Markov position noise (std in metres, 30 s correlation) to the fixes.
    """
    if not 0 <= jpeg_quality <= 100:
        raise ValueError(f"jpeg_quality must be in [0, 100], got {jpeg_quality}")
    if jitter_s < 0 or gps_noise_m < 0:
        raise ValueError("jitter_s and gps_noise_m must be >= 0")
    light = Lighting(kind=lighting, seed=seed) if isinstance(lighting, str) else lighting
    truth = result.truth
    t_all = truth["t_ns"].to_numpy()
    t0, t1 = int(t_all[0]), int(t_all[-1])
    b = cg_to_rear_m(result)
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence([int(seed), 0x0DA]).spawn(8)]

    def build(tmp: Path) -> dict:
        summary = _write_streams(tmp, truth, t0, t1, rngs, steering_hz, pedal_hz, imu_hz, gear_hz, gps_hz,
                                 jitter_s, origin_lat_lon, origin_alt_m, gps_noise_m, quantise)
        cam_t = _stream_times(t0, t1, camera_hz, jitter_s, rngs[6])
        s = _sample(truth, cam_t, ("x_m", "y_m", "yaw_rad"))
        rear_x = s["x_m"] - b * np.cos(s["yaw_rad"])
        rear_y = s["y_m"] - b * np.sin(s["yaw_rad"])
        road = result.road
        scene = RoadScene(road.x_m, road.y_m, road.heading_rad, road.lane_width_m, lighting=light)
        (tmp / "center").mkdir()
        names = np.char.add(np.char.add("center/", cam_t.astype(str)), ".jpg")
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
        jpeg_bytes = 0
        for k, img in enumerate(scene.render_many(rear_x, rear_y, s["yaw_rad"], camera)):
            ok, buf = cv2.imencode(".jpg", img, params)
            if not ok:
                raise RuntimeError(f"frame {k}: JPEG encoding failed")
            (tmp / str(names[k])).write_bytes(buf.tobytes())
            jpeg_bytes += buf.size
        n = cam_t.size
        w, h = np.full(n, camera.width), np.full(n, camera.height)
        fid = np.full(n, "center_camera")
        _write(tmp / "camera.csv", csv_text(UDACITY_COLUMNS["camera.csv"],
                                            [_ints(cam_t), _ints(w), _ints(h), fid, names]))
        st, gp = summary.pop("_steering"), summary.pop("_gps")
        interp = [_interp_held(cam_t, st[0], v, t0) for v in st[1:]]
        interp += [_interp_held(cam_t, gp[0], v, t0) for v in gp[1:]]
        _write(tmp / "interpolated.csv", csv_text(UDACITY_COLUMNS["interpolated.csv"], [
            pandas_datetime_str(cam_t), _ints(cam_t), _ints(w), _ints(h), fid, names,
            *(py2_float_str(v) for v in interp)]))
        summary["camera"] = {"rows": int(n), "hz": camera_hz, "width": camera.width, "height": camera.height,
                             "frame_id": "center_camera", "jpeg_quality": int(jpeg_quality),
                             "jpeg_bytes": int(jpeg_bytes), "lighting": light.kind,
                             "brightness": light.brightness, "lighting_seed": light.seed,
                             "pose": "rear axle (CG - b * heading)"}
        summary.update({
            "format": "udacity-driving-reader bagdump.py CSV export",
            "seed": int(seed), "jitter_s": jitter_s, "quantise": quantise,
            "start_ns": t0, "end_ns": t1, "duration_s": (t1 - t0) / 1e9,
            "pedal_map": {"throttle_input": f"{THROTTLE_PEDAL_RANGE[0]} + "
                                            f"{THROTTLE_PEDAL_RANGE[1] - THROTTLE_PEDAL_RANGE[0]:.2f}"
                                            " x throttle",
                          "brake_input": f"{BRAKE_PEDAL_RANGE[0]} + "
                                         f"{BRAKE_PEDAL_RANGE[1] - BRAKE_PEDAL_RANGE[0]:.2f}"
                                         f" x min(brake_pressure_pa / {BRAKE_FULL_PEDAL_PA:g}, 1)"},
        })
        return summary

    return replace_dir_atomic(out_dir, build)


def _write_streams(tmp: Path, truth: pl.DataFrame, t0: int, t1: int, rngs: list[np.random.Generator],
                   steering_hz: float, pedal_hz: float, imu_hz: float, gear_hz: float, gps_hz: float,
                   jitter_s: float, origin_lat_lon: tuple[float, float], origin_alt_m: float,
                   gps_noise_m: float, quantise: bool) -> dict[str, Any]:
    """steering/throttle/brake/gear/imu/gps.csv; returns the summary plus the steering and gps arrays."""
    f = py2_float_str
    t = _stream_times(t0, t1, steering_hz, jitter_s, rngs[0])
    s = _sample(truth, t, ("steering_wheel_angle_rad", "steering_torque_nm", "speed_mps"))
    angle, torque, speed = steering_fields(s["steering_wheel_angle_rad"], s["steering_torque_nm"],
                                           s["speed_mps"], quantise)
    _write(tmp / "steering.csv", csv_text(UDACITY_COLUMNS["steering.csv"],
                                          [_ints(t), f(angle), f(torque), f(speed)]))
    summary: dict[str, Any] = {"steering": {"rows": int(t.size), "hz": steering_hz},
                               "_steering": (t, angle, torque, speed)}

    tt = _stream_times(t0, t1, pedal_hz, jitter_s, rngs[1])
    thr = pedal_fields(_sample(truth, tt, ("throttle",))["throttle"], THROTTLE_PEDAL_RANGE, quantise)
    _write(tmp / "throttle.csv", csv_text(UDACITY_COLUMNS["throttle.csv"], [_ints(tt), f(thr)]))
    tb = _stream_times(t0, t1, pedal_hz, jitter_s, rngs[2])
    brk = pedal_fields(brake_fraction(_sample(truth, tb, ("brake_pressure_pa",))["brake_pressure_pa"]),
                       BRAKE_PEDAL_RANGE, quantise)
    _write(tmp / "brake.csv", csv_text(UDACITY_COLUMNS["brake.csv"], [_ints(tb), f(brk)]))
    summary["throttle"] = {"rows": int(tt.size), "hz": pedal_hz}
    summary["brake"] = {"rows": int(tb.size), "hz": pedal_hz}

    tg = _stream_times(t0, t1, gear_hz, jitter_s, rngs[3])
    _write(tmp / "gear.csv", csv_text(UDACITY_COLUMNS["gear.csv"], [
        _ints(tg), _ints(np.full(tg.size, GEAR_DRIVE)), _ints(np.full(tg.size, GEAR_NONE))]))
    summary["gear"] = {"rows": int(tg.size), "hz": gear_hz}

    ti = _stream_times(t0, t1, imu_hz, jitter_s, rngs[4])
    si = _sample(truth, ti, ("ax_mps2", "ay_mps2"))
    acc = [si["ax_mps2"], si["ay_mps2"], np.full(ti.size, GRAVITY_MPS2)]
    if quantise:
        acc = [_steps(a, IMU_STEP_MPS2, -32768, 32767) * IMU_STEP_MPS2 for a in acc]
    _write(tmp / "imu.csv", csv_text(UDACITY_COLUMNS["imu.csv"], [_ints(ti), *(f(a) for a in acc)]))
    summary["imu"] = {"rows": int(ti.size), "hz": imu_hz, "axes": "REP 103: x forward, y left, z up (+g)"}

    tp = _stream_times(t0, t1, gps_hz, jitter_s, rngs[5])
    sp = _sample(truth, tp, ("x_m", "y_m"))
    east, north = sp["x_m"], sp["y_m"]
    if gps_noise_m > 0 and tp.size:
        bw = 1.0 / (2.0 * math.pi * GPS_NOISE_TAU_S)
        east = east + gauss_markov_noise(tp.size, gps_noise_m, bw, 1.0 / gps_hz, rngs[7])
        north = north + gauss_markov_noise(tp.size, gps_noise_m, bw, 1.0 / gps_hz, rngs[7])
    lat, lon, alt = enu_to_geodetic(east, north, np.zeros(tp.size), (*origin_lat_lon, origin_alt_m))
    if quantise:
        lat, lon = np.rint(lat * GPS_DEG_STEPS) / GPS_DEG_STEPS, np.rint(lon * GPS_DEG_STEPS) / GPS_DEG_STEPS
        alt = np.rint(alt / GPS_ALT_STEP_M) * GPS_ALT_STEP_M
    _write(tmp / "gps.csv", csv_text(UDACITY_COLUMNS["gps.csv"], [
        _ints(tp), _ints(np.full(tp.size, NAVSAT_STATUS_FIX)), _ints(np.full(tp.size, NAVSAT_SERVICE_GPS)),
        f(lat), f(lon), f(alt)]))
    summary["gps"] = {"rows": int(tp.size), "hz": gps_hz,
                      "origin_lat_lon_alt": [*origin_lat_lon, origin_alt_m],
                      "noise_m": gps_noise_m, "position": "CG"}
    summary["_gps"] = (tp, lat, lon, alt)
    return summary
