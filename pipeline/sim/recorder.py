"""The simulated testbed's recorders: a SimResult -> the raw files a real KIA Soul EV drive produces.

Per drive directory: `can.log` (candump -L, OBD bus can0 + OSCC control bus can1, encoded from the
project's DBC), optionally `can.mcap`, `front.mp4` + `front.frames.csv`, `gnss.csv`, `meta.yaml` and
`truth.parquet` (the simulator's own state; for tests and the noise floor only). Sensor values are
sampled from the truth at each frame's logged time (no transport latency is modelled). Faults are
injected with a seeded RNG and their exact counts are written to meta.yaml, so the data-quality report
can be checked against them. A drive may also have CAN logging outages (`DriveSpec.outages`): the logger
writes no frame, on any bus, in [start, start + duration) (the car, the truth, the camera and the GNSS
go on); meta.yaml's `can.outages` records each with the frames it lost.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from pipeline import __version__
from pipeline.core.atomic import replace_dir_atomic, write_bytes_atomic
from pipeline.core.startup import lazy_import
from pipeline.dbc.rules import message_roles
from pipeline.sim.camera import CameraParams, Lighting
from pipeline.sim.can_encode import (
    binary_series,
    candump_lines,
    clip_to_signal_ranges,
    concat_frames,
    encode_frames,
)
from pipeline.sim.render_pool import render_frames_parallel
from pipeline.sim.simulate import SimResult
from pipeline.sim.vehicle import cg_to_rear_m
from pipeline.vehicle.signal_map import Vehicle
from pipeline.video.codec import write_frame_index, write_video

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

# Earth radius for the local tangent-plane -> WGS84 conversion (equirectangular; fine over a few km).
EARTH_RADIUS_M = 6_378_137.0
# Background traffic on IDs the KIA DBC does not describe (other ECUs on the OBD bus): (id, Hz, bytes).
BACKGROUND_IDS = ((0x18F, 100.0, 8), (0x316, 50.0, 8), (0x329, 50.0, 8), (0x545, 10.0, 8), (0x7DF, 1.0, 8))


@dataclass(frozen=True)
class RecordingParams:
    """Sensor and recording settings of the simulated testbed (params.yaml `simulate.recording`)."""

    can_jitter_frac: float = 0.03  # std of CAN timestamp jitter as a fraction of the message period
    drop_rate: float = 0.001  # share of CAN frames lost (never logged)
    corrupt_rate: float = 0.0005  # share of logged lines damaged (truncated or garbled)
    background_traffic: bool = True  # frames on IDs the DBC does not describe
    mcap: bool = False  # also write the frames as can.mcap (ROS 2 can_msgs/Frame)
    camera_hz: float = 20.0  # front camera frame rate
    camera_jitter_s: float = 0.002  # std of camera timestamp jitter
    camera: dict = field(default_factory=lambda: {"width": 200, "height": 66})  # CameraParams fields
    lighting: str = "sunny"  # sunny | overcast | shadows
    brightness: float = 1.0  # lighting brightness factor
    gnss_hz: float = 10.0  # GNSS/INS pose rate
    gnss_noise_m: float = 0.03  # std of GNSS position noise (RTK-grade)
    gnss_heading_noise_rad: float = 0.002  # std of INS heading noise
    # local plane origin (GIST campus, Gwangju, where the paper's testbed drove)
    origin_lat_deg: float = 35.2285
    origin_lon_deg: float = 126.8430
    render_workers: int | None = None  # camera render processes (None: one per core for long drives)

    @classmethod
    def from_dict(cls, d: Mapping | None) -> RecordingParams:
        """Build from a params.yaml mapping; unknown keys are an error naming them."""
        d = dict(d or {})
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"simulate.recording: unknown keys {sorted(unknown)}")
        return cls(**d)


# message -> function(truth sampled at frame times) -> physical signal values. Signals not listed are 0
# (status/diagnostic bits: "ok"); counters, checksums and magic bytes are filled in by the encoder.
Sampler = Callable[[Mapping[str, np.ndarray]], dict[str, np.ndarray]]
DEG = 180.0 / math.pi


def _zeros(n: int) -> np.ndarray:
    return np.zeros(n)


OBD_MESSAGES: dict[str, Sampler] = {
    "SAS11": lambda s: {
        "SAS_Angle": s["steering_wheel_angle_rad"] * DEG,
        "SAS_Speed": np.abs(s["steering_wheel_rate_radps"]) * DEG,
        "SAS_Stat": np.full(len(s["t"]), 7.0),  # angle calibrated, sensor ok (bit field)
    },
    "WHEEL_SPEEDS": lambda s: {
        f"WHEEL_SPEED_{w}": s[f"wheel_speed_{w.lower()}_mps"] * 3.6 for w in ("FL", "FR", "RL", "RR")
    },
    "ESP12": lambda s: {
        "LAT_ACCEL": s["ay_mps2"],
        "LONG_ACCEL": s["ax_mps2"],
        "CYL_PRES": s["brake_pressure_pa"] / 1e5,
        "YAW_RATE": s["yaw_rate_radps"] * DEG,
    },
    "MDPS12": lambda s: {
        "CR_Mdps_StrColTq": s["steering_torque_nm"],
        "CR_Mdps_StrTq": s["steering_torque_nm"],
        "CR_Mdps_OutTq": _zeros(len(s["t"])),
    },
    "E_EMS11": lambda s: {
        "Accel_Pedal_Pos": s["throttle"] * 254.0,
        # brake pedal travel: a monotone map of line pressure (0..~80 bar -> 0..255), documented estimate
        "Brake_Pedal_Pos": np.minimum(255.0, s["brake_pressure_pa"] / 8e6 * 255.0),
    },
}
# OSCC modules report every 20 ms; during human driving they are disabled and see no override.
OSCC_REPORTS = ("BRAKE_REPORT", "STEERING_REPORT", "THROTTLE_REPORT")


def _schedule(t_start: int, t_end: int, period_ns: int, jitter_frac: float, phase: float,
              rng: np.random.Generator) -> np.ndarray:
    """Frame times of a periodic sender: nominal grid with a phase, Gaussian jitter, sorted, in range."""
    n = int((t_end - t_start - phase * period_ns) // period_ns) + 1
    nominal = t_start + int(phase * period_ns) + np.arange(n, dtype=np.int64) * period_ns
    jit = rng.normal(0.0, jitter_frac * period_ns, n).clip(-0.45 * period_ns, 0.45 * period_ns)
    t = np.sort(nominal + jit.astype(np.int64))
    return t[(t >= t_start) & (t <= t_end)]


def _sample_truth(truth: pl.DataFrame, t_ns: np.ndarray) -> dict[str, np.ndarray]:
    """Every numeric truth column linearly interpolated at the given times (yaw unwrapped first)."""
    tt = truth["t_ns"].to_numpy()
    rel = (t_ns - tt[0]).astype(np.float64)
    base = (tt - tt[0]).astype(np.float64)
    out: dict[str, np.ndarray] = {"t": t_ns}
    for c in truth.columns:
        if c in ("t_ns",) or not truth[c].dtype.is_numeric():
            continue
        v = truth[c].to_numpy().astype(np.float64)
        if c == "yaw_rad":
            v = np.unwrap(v)
        out[c] = np.interp(rel, base, v)
    return out


def encode_can(result: SimResult, vehicle: Vehicle, rec: RecordingParams, rng: np.random.Generator
               ) -> tuple[pl.DataFrame, dict]:
    """All CAN frames of a drive (before drops/corruption) and the per-signal clip counts."""
    db = vehicle.databases()["can0"]
    t = result.truth["t_ns"].to_numpy()
    t0, t1 = int(t[0]), int(t[-1])
    tables, clipped = [], {}
    for name in (*OBD_MESSAGES, *OSCC_REPORTS):
        msg = db.get_message_by_name(name)
        period = int(msg.cycle_time * 1_000_000)
        times = _schedule(t0, t1, period, rec.can_jitter_frac, rng.uniform(0, 1), rng)
        if name in OBD_MESSAGES:
            s = _sample_truth(result.truth, times)
            values = OBD_MESSAGES[name](s)
        else:
            values = {}
        roles = message_roles(msg)
        filled = {roles.counter, roles.checksum, *roles.constants}
        values = {sig.name: values.get(sig.name, np.zeros(len(times))) for sig in msg.signals
                  if sig.name not in filled}
        values, counts = clip_to_signal_ranges(msg, values)
        clipped.update({f"{name}.{k}": int(v) for k, v in counts.items() if v})
        tables.append(encode_frames(msg, values, times, counter_start=int(rng.integers(0, 16))))
    if rec.background_traffic:
        for fid, hz, length in BACKGROUND_IDS:
            times = _schedule(t0, t1, int(1e9 / hz), rec.can_jitter_frac, rng.uniform(0, 1), rng)
            payload = rng.integers(0, 256, size=(len(times), length), dtype=np.uint8)
            tables.append(pl.DataFrame({
                "t_ns": times, "bus": ["can0"] * len(times), "id": np.full(len(times), fid, np.uint32),
                "extended": np.zeros(len(times), bool), "fd": np.zeros(len(times), bool),
                "dlc": np.full(len(times), length, np.uint8),
                "data": binary_series(payload),
            }))
    return concat_frames(tables), clipped


@dataclass(frozen=True)
class CanOutage:
    """A CAN logging outage: no frame is logged, on any bus, in [start_s, start_s + duration_s) from the
    drive's start (params.yaml `simulate.kia.<drive>.outages: [{start_s: .., duration_s: ..}]`)."""

    start_s: float
    duration_s: float

    @classmethod
    def from_dict(cls, where: str, d: Mapping) -> CanOutage:
        if not isinstance(d, Mapping):
            raise ValueError(f"{where}: expected a mapping {{start_s, duration_s}}, got {type(d).__name__}")
        unknown = set(d) - set(cls.__dataclass_fields__)
        missing = set(cls.__dataclass_fields__) - set(d)
        if unknown or missing:
            raise ValueError(f"{where}: unknown keys {sorted(unknown)}" if unknown
                             else f"{where}: missing keys {sorted(missing)}")
        out = cls(start_s=float(d["start_s"]), duration_s=float(d["duration_s"]))
        if not (math.isfinite(out.start_s) and out.start_s >= 0):
            raise ValueError(f"{where}: start_s must be >= 0, got {d['start_s']!r}")
        if not (math.isfinite(out.duration_s) and out.duration_s > 0):
            raise ValueError(f"{where}: duration_s must be > 0, got {d['duration_s']!r}")
        return out


def apply_outages(frames: pl.DataFrame, outages: tuple[CanOutage, ...], t0_ns: int
                  ) -> tuple[pl.DataFrame, list[dict]]:
    """The frames the logger writes around its outages (every bus), and one record per outage for
    meta.yaml: its span (s from t0_ns, and epoch ns, [start, end)) and the frames it lost. No outages:
    the frames unchanged."""
    if not outages:
        return frames, []
    t = frames["t_ns"].to_numpy()
    lost = np.zeros(len(t), dtype=bool)
    records = []
    for o in outages:
        start = t0_ns + int(round(o.start_s * 1e9))
        end = t0_ns + int(round((o.start_s + o.duration_s) * 1e9))
        inside = (t >= start) & (t < end)
        records.append({"start_s": o.start_s, "duration_s": o.duration_s, "start_ns": start, "end_ns": end,
                        "frames_lost": int(np.count_nonzero(inside & ~lost))})
        lost |= inside
    return frames.filter(pl.Series(~lost)), records


def inject_faults(frames: pl.DataFrame, rec: RecordingParams, rng: np.random.Generator
                  ) -> tuple[bytes, dict]:
    """Drop frames, format as candump -L and damage some lines; returns the log bytes and exact counts."""
    frames = frames.sort("t_ns", maintain_order=True)
    keep = rng.random(len(frames)) >= rec.drop_rate
    dropped = frames.filter(~pl.Series(keep))
    dropped_per_id = {f"{b}:{i:03X}": int(n) for b, i, n in
                      dropped.group_by("bus", "id").len().sort("bus", "id").iter_rows()}
    frames = frames.filter(pl.Series(keep))
    lines = candump_lines(frames)
    n = len(lines)
    bad = np.flatnonzero(rng.random(n) < rec.corrupt_rate)
    kinds = rng.integers(0, 2, len(bad))
    lines_list = lines.to_list()
    truncated = garbled = 0
    for i, k in zip(bad.tolist(), kinds.tolist(), strict=True):
        line = lines_list[i]
        if k == 0:  # a line cut mid-payload at an odd hex digit (a partial write): unparsable
            hash_at = line.index("#")
            cut = hash_at + 2 + 2 * int(rng.integers(0, max(1, (len(line) - hash_at - 2) // 2)))
            lines_list[i] = line[:cut]
            truncated += 1
        else:  # bit rot in the timestamp/interface field: unparsable
            lines_list[i] = line.replace(")", "]", 1).replace("can", "c?n", 1)
            garbled += 1
    data = ("\n".join(lines_list) + "\n").encode()
    faults = {
        "frames_generated": len(frames) + len(dropped),
        "frames_dropped": len(dropped),
        "dropped_per_id": dropped_per_id,
        "lines_written": n,
        "lines_corrupted": len(bad),
        "lines_truncated": truncated,
        "lines_garbled": garbled,
        "corrupted_line_numbers": (bad + 1).tolist()[:1000],
    }
    return data, faults


def record_gnss(result: SimResult, rec: RecordingParams, rng: np.random.Generator) -> pl.DataFrame:
    """GNSS/INS pose at `gnss_hz`: local x/y (m), WGS84 lat/lon, heading (rad, CCW from east), speed."""
    t = result.truth["t_ns"].to_numpy()
    times = _schedule(int(t[0]), int(t[-1]), int(1e9 / rec.gnss_hz), 0.0, 0.0, rng)
    s = _sample_truth(result.truth, times)
    x = s["x_m"] + rng.normal(0, rec.gnss_noise_m, len(times))
    y = s["y_m"] + rng.normal(0, rec.gnss_noise_m, len(times))
    lat0 = math.radians(rec.origin_lat_deg)
    lat = rec.origin_lat_deg + np.degrees(y / EARTH_RADIUS_M)
    lon = rec.origin_lon_deg + np.degrees(x / (EARTH_RADIUS_M * math.cos(lat0)))
    heading = np.angle(np.exp(1j * (s["yaw_rad"] + rng.normal(0, rec.gnss_heading_noise_rad, len(times)))))
    return pl.DataFrame({
        "t_ns": times, "lat_deg": lat, "lon_deg": lon, "x_m": x, "y_m": y,
        "heading_rad": heading, "speed_mps": np.abs(s["speed_mps"] + rng.normal(0, 0.02, len(times))),
    })


def record_camera(result: SimResult, rec: RecordingParams, out_dir: Path, rng: np.random.Generator,
                  seed: int) -> dict:
    """Render the front camera along the driven pose, write front.mp4 and front.frames.csv."""
    t = result.truth["t_ns"].to_numpy()
    period = int(1e9 / rec.camera_hz)
    nominal = np.arange(int(t[0]), int(t[-1]), period, dtype=np.int64)
    times = nominal + (rng.normal(0, rec.camera_jitter_s * 1e9, len(nominal))
                       .clip(-period / 3, period / 3).astype(np.int64))
    times = times[(times >= t[0]) & (times <= t[-1])]
    s = _sample_truth(result.truth, times)
    road = result.road
    cam = CameraParams(**rec.camera)
    lighting = Lighting(kind=rec.lighting, brightness=rec.brightness, seed=seed)
    # the camera is mounted relative to the rear axle; the truth pose is the centre of gravity
    b = cg_to_rear_m(result)
    rear_x, rear_y = s["x_m"] - b * np.cos(s["yaw_rad"]), s["y_m"] - b * np.sin(s["yaw_rad"])
    frames = render_frames_parallel((road.x_m, road.y_m, road.heading_rad, road.lane_width_m), lighting,
                                    rear_x, rear_y, s["yaw_rad"], cam, workers=rec.render_workers)
    n = write_video(frames, out_dir / "front.mp4", fps=rec.camera_hz)
    write_frame_index(out_dir / "front.frames.csv", np.arange(n), times[:n])
    return {"frames": int(n), "fps": rec.camera_hz, "width": cam.width, "height": cam.height,
            "lighting": rec.lighting}


def normalised_noise_floor(noise_rms: Mapping[str, float], vehicle: Vehicle) -> dict[str, float]:
    """The driver-noise RMS in the units the models predict (throttle, brake in [0,1], torque in [-1,1])."""
    ch = vehicle.channels
    brake_span = ch["brake"].range[1] - ch["brake"].range[0]
    thr_span = ch["throttle"].range[1] - ch["throttle"].range[0]
    tq = max(abs(ch["steering_torque"].range[0]), abs(ch["steering_torque"].range[1]))
    return {
        "throttle": noise_rms["throttle"] / thr_span,
        "brake": noise_rms["brake_pressure_pa"] / brake_span,
        "torque": noise_rms["steering_torque_nm"] / tq,
    }


def write_drive(result: SimResult, vehicle: Vehicle, out_dir: Path, *, rec: RecordingParams, seed: int,
                dataset: str, drive: str, extra_meta: Mapping | None = None,
                outages: tuple[CanOutage, ...] = ()) -> dict:
    """Write every raw file of one drive into `out_dir` (built in a temp dir, then renamed into place).

    `outages`: CAN logging outages (no frame in can.log, or can.mcap, inside them; meta `can.outages`)."""
    def build(tmp: Path) -> dict:
        rng_can, rng_fault, rng_gnss, rng_cam = (np.random.default_rng(s) for s in
                                                 np.random.SeedSequence([seed, 0xCA7]).spawn(4))
        frames, clipped = encode_can(result, vehicle, rec, rng_can)
        frames, outage_records = apply_outages(frames, outages, int(result.truth["t_ns"][0]))
        log, faults = inject_faults(frames, rec, rng_fault)
        if outage_records:  # only then: a drive without outages keeps its meta.yaml byte for byte
            faults["outages"] = outage_records
            faults["frames_generated"] += sum(r["frames_lost"] for r in outage_records)
        write_bytes_atomic(log, tmp / "can.log")
        if rec.mcap:
            from pipeline.frames.mcap_frames import write_mcap_frames

            write_mcap_frames(frames, tmp / "can.mcap")
        record_gnss(result, rec, rng_gnss).write_csv(tmp / "gnss.csv")
        camera = record_camera(result, rec, tmp, rng_cam, seed)
        result.truth.write_parquet(tmp / "truth.parquet", compression="zstd")
        meta = {
            "dataset": dataset,
            "drive": drive,
            "vehicle": vehicle.name,
            "software": f"n2c {__version__}",
            "seed": seed,
            "scenario": result.meta["scenario"],
            "duration_s": float(result.meta["duration_s"]),
            "distance_m": float(result.meta["distance_m"]),
            "start_epoch_ns": int(result.truth["t_ns"][0]),
            "time_base": "t_ns: int64 UTC epoch nanoseconds",
            "noise_floor_rms": {k: float(v) for k, v in result.noise_rms.items()},
            "noise_floor_rms_normalised": normalised_noise_floor(result.noise_rms, vehicle),
            "can": {"buses": {"can0": "OBD-II (OSCC gateway)", "can1": "OSCC control"},
                    "messages": [*OBD_MESSAGES, *OSCC_REPORTS],
                    "background_ids": ([f"{i:03X}" for i, _, _ in BACKGROUND_IDS]
                                       if rec.background_traffic else []),
                    "clipped_to_dbc_range": clipped, **faults},
            "camera": camera,
            "gnss": {"hz": rec.gnss_hz, "noise_m": rec.gnss_noise_m,
                     "origin_lat_deg": rec.origin_lat_deg, "origin_lon_deg": rec.origin_lon_deg},
            "recording": asdict(rec),
            "sim": {k: v for k, v in result.meta.items() if k not in ("vehicle",)},
            **(dict(extra_meta) if extra_meta else {}),
        }
        (tmp / "meta.yaml").write_text(yaml.safe_dump(meta, sort_keys=False, width=100))
        for p in tmp.iterdir():
            os.chmod(p, 0o644)
        return meta

    return replace_dir_atomic(out_dir, build)


def parse_utc(text: str) -> int:
    """'2020-06-01T09:00:00Z' -> int64 UTC epoch nanoseconds (a time zone is required)."""
    from datetime import datetime

    dt = datetime.fromisoformat(str(text).replace("Z", "+00:00"))
    if dt.tzinfo is None:
        raise ValueError(f"start_utc {text!r} has no time zone; write it as UTC, e.g. 2020-06-01T09:00:00Z")
    return int(dt.timestamp()) * 1_000_000_000 + dt.microsecond * 1000


@dataclass(frozen=True)
class DriveSpec:
    """One simulated drive (params.yaml `simulate.kia.<drive>`)."""

    scenario: str  # road generator: train | test | mixed (pipeline.sim.road.SCENARIOS)
    seed: int  # driver noise and sensor seed
    duration_s: float  # simulated time
    start_utc: str  # wall-clock start of the recording (UTC)
    road_seed: int | None = None  # None: the scenario's own road
    length_m: float | None = None  # road length (None: the scenario's default)
    style: str = "normal"  # driver preset: calm | normal | sporty
    lighting: str | None = None  # overrides simulate.recording.lighting for this drive
    outages: tuple[CanOutage, ...] = ()  # CAN logging outages (kia drives), in time order, not overlapping

    @classmethod
    def from_dict(cls, name: str, d: Mapping) -> DriveSpec:
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"simulate drive {name}: unknown keys {sorted(unknown)}")
        d = dict(d)
        if "outages" in d:
            raw = d["outages"] or []
            if not isinstance(raw, list | tuple):
                raise ValueError(f"simulate drive {name}: outages must be a list of {{start_s, duration_s}}")
            d["outages"] = tuple(CanOutage.from_dict(f"simulate drive {name}: outages[{i}]", o)
                                 for i, o in enumerate(raw))
        spec = cls(**d)
        spec.check_outages(name)
        return spec

    def check_outages(self, name: str) -> None:
        """Outages in time order, not overlapping, each starting inside the drive."""
        for i, o in enumerate(self.outages):
            if o.start_s >= self.duration_s:
                raise ValueError(f"simulate drive {name}: outages[{i}] starts at {o.start_s} s, "
                                 f"after the drive's {self.duration_s} s")
            if i and o.start_s < self.outages[i - 1].start_s + self.outages[i - 1].duration_s:
                raise ValueError(f"simulate drive {name}: outages[{i}] starts before outages[{i - 1}] ends "
                                 "(list them in time order, not overlapping)")

    def meta(self) -> dict:
        """The spec as meta.yaml records it (`outages` only where the drive has some)."""
        d = asdict(self)
        outages = d.pop("outages")
        if outages:
            d["outages"] = [dict(o) for o in outages]
        return d


def simulate_and_record(name: str, spec: DriveSpec, vehicle: Vehicle, rec: RecordingParams, out_dir: Path, *,
                        dataset: str, dt_s: float = 0.01) -> dict:
    """Generate the road, drive it, and write the raw recording of drive `name` into out_dir."""
    from dataclasses import replace

    from pipeline.sim.road import generate_road
    from pipeline.sim.simulate import simulate_drive
    from pipeline.sim.vehicle import VehicleParams

    road = generate_road(spec.scenario, seed=spec.road_seed, length_m=spec.length_m)
    result = simulate_drive(road, VehicleParams.from_dict(vehicle.constants, ignore_unknown=True), spec.style,
                            duration_s=spec.duration_s, dt_s=dt_s, seed=spec.seed,
                            start_epoch_ns=parse_utc(spec.start_utc))
    if spec.lighting:
        rec = replace(rec, lighting=spec.lighting)
    return write_drive(result, vehicle, out_dir, rec=rec, seed=spec.seed, dataset=dataset, drive=name,
                       extra_meta={"spec": spec.meta()}, outages=spec.outages)


def simulate_udacity(name: str, spec: DriveSpec, constants: Mapping[str, float], export: Mapping,
                     out_dir: Path, *, dt_s: float = 0.01) -> dict:
    """Drive a Lincoln-MKZ-like car on a generated road and write it in the Udacity export format."""
    if spec.outages:
        raise ValueError(f"simulate.udacity.{name}: outages are simulated for CAN-logged (kia) drives only")
    from pipeline.sim.road import generate_road
    from pipeline.sim.simulate import simulate_drive
    from pipeline.sim.udacity_export import write_udacity_drive
    from pipeline.sim.vehicle import VehicleParams

    road = generate_road(spec.scenario, seed=spec.road_seed, length_m=spec.length_m)
    result = simulate_drive(road, VehicleParams.from_dict(constants, ignore_unknown=True), spec.style,
                            duration_s=spec.duration_s, dt_s=dt_s, seed=spec.seed,
                            start_epoch_ns=parse_utc(spec.start_utc))
    opts = dict(export)
    cam = CameraParams(**opts.pop("camera", {}))
    if "origin_lat_lon" in opts:
        opts["origin_lat_lon"] = tuple(opts["origin_lat_lon"])
    summary = write_udacity_drive(result, out_dir, camera=cam, lighting=spec.lighting or "sunny",
                                  seed=spec.seed, **opts)
    return {"drive": name, "duration_s": float(result.meta["duration_s"]), **summary}
