"""Udacity self-driving-car data (udacity-driving-reader `bagdump` CSV export) -> the canonical timeline.

The format (one folder per drive, as the last version of rwightman/udacity-driving-reader
`script/bagdump.py` writes it from the dbw_mkz ROS bags of Udacity's Lincoln MKZ):
  steering.csv      timestamp,angle,torque,speed           /vehicle/steering_report, 50 Hz: steering WHEEL
                    angle rad (positive = left, ROS REP 103 = ISO 8855), driver torque N.m, speed m/s
  throttle.csv      timestamp,throttle_input               /vehicle/throttle_report pedal_input, 0.15..0.80
  brake.csv         timestamp,brake_input                  /vehicle/brake_report pedal_input, 0.15..0.50
  gear.csv          timestamp,gear_state,gear_cmd          dbw_mkz_msgs/Gear (4 = DRIVE, 0 = NONE)
  imu.csv           timestamp,ax,ay,az                     /vehicle/imu/data_raw linear acceleration
  gps.csv           timestamp,status,service,lat,long,alt  /vehicle/gps/fix (NavSatFix), 1 Hz
  camera.csv        timestamp,width,height,frame_id,filename   one row per image of every camera
                    (frame_id left_camera / center_camera / right_camera, filename center/<timestamp>.jpg)
  interpolated.csv  index,timestamp,width,height,frame_id,filename,angle,torque,speed,lat,long,alt
                    the camera rows with steering and gps values time-interpolated at each frame
`timestamp` is the ROS header stamp in integer UTC epoch nanoseconds. Older bagdump versions add a `seq`
column and write gps.csv as seq,timestamp,latitude,longitude; both are accepted (extra columns are
ignored, `latitude`/`longitude` are read as lat/long).

Import contract (`udacity_timeline`): the vehicle map (dbc/lincoln_mkz/vehicle.yaml) names, per canonical
channel, `<file stem>.<column>` as its `signal` (e.g. steering.angle); values go through `Channel.to_si`
here and `build_timeline(values_are_si=True)` there, so resampling, staleness, segmentation, clipping and
normalisation are exactly those of the CAN path. The map has `source: udacity_csv` (no DBC). There are no
wheel speeds in the export: the speed is the canonical `vehicle_speed` channel (steering.speed), which
`features.channel_features` puts into `speed_mps` for a map without wheel speeds; the four wheel-speed
columns stay null. `frame` is the row index (0-based, data rows)
into camera.csv of the nearest frame of one camera (default center_camera). The pose is the GPS track in
a local ENU plane (x east, y north, metres) about the first valid fix (exact WGS84 geodetic -> ECEF ->
ENU), with `yaw_rad` the course over ground from the neighbouring fixes (null where the car moves less
than `course_min_move_m` between them): a GPS track direction, not the body heading.

Bad input: a missing folder or a missing file that a required channel needs raises `UdacityFormatError`
naming it; a file whose header lacks a column the map names raises too. A row that does not parse (wrong
field count, non-integer timestamp, non-numeric value, empty line) is skipped and counted with its line
number (`bad_rows="skip"`, the default) or raises naming file and line (`bad_rows="error"`).

Reading the CSVs and the camera frames (`udacity_frames`) is `pipeline.udacity.export`, which this
importer builds on; it holds no timeline, so the camera-frames stage does not depend on the resampler.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.timeline.resample import TimelineReport, build_timeline
from pipeline.udacity.export import (
    NAVSAT_STATUS_NO_FIX,
    ColumnKind,
    FileReport,
    UdacityFormatError,
    camera_rows,
    read_udacity_csv,
)
from pipeline.udacity.format import CAMERA_FRAME_IDS as CAMERA_FRAME_IDS
from pipeline.udacity.format import SOURCE, UDACITY_COLUMNS
from pipeline.udacity.format import UDACITY_SIGNAL_UNITS as UDACITY_SIGNAL_UNITS
from pipeline.udacity.geodesy import geodetic_to_enu

cv2 = lazy_import("cv2")  # on first use: a stage process imports this module before its work
pl = lazy_import("polars")

# --------------------------------------------------------------------------------------------- format

# the export's layout lives in pipeline.udacity.format (shared with vehicle.signal_map); re-exported here


# -------------------------------------------------------------------------------------------- reading




@dataclass
class UdacityDrive:
    """One export folder read for a vehicle map: channels in SI, camera frames, GPS pose, file reports."""

    path: Path
    channels: dict[str, tuple[np.ndarray, np.ndarray]]  # canonical channel -> (t_ns int64, SI float64)
    frames: pl.DataFrame | None  # index (camera.csv row), t_ns, width, height, frame_id, filename
    pose: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None  # t_ns, x_m, y_m, yaw_rad (ENU)
    origin: tuple[float, float, float] | None  # first valid fix: lat deg, lon deg, alt m
    files: dict[str, FileReport] = field(default_factory=dict)
    missing_files: list[str] = field(default_factory=list)  # optional files not present
    gps_no_fix: int = 0  # gps rows skipped: status NO_FIX or non-finite / zero lat,long
    yaw_unknown: int = 0  # fixes without a course (the car moved less than course_min_move_m)

    def summary(self) -> dict[str, Any]:
        """JSON-ready description (no arrays)."""
        return {
            "path": str(self.path),
            "channels": {k: int(v[0].size) for k, v in self.channels.items()},
            "frames": None if self.frames is None else self.frames.height,
            "pose_fixes": None if self.pose is None else int(self.pose[0].size),
            "origin": list(self.origin) if self.origin else None,
            "files": {k: asdict(v) for k, v in self.files.items()},
            "missing_files": list(self.missing_files),
            "gps_no_fix": self.gps_no_fix,
            "yaw_unknown": self.yaw_unknown,
        }


def course_over_ground(t_ns: np.ndarray, x_m: np.ndarray, y_m: np.ndarray, min_move_m: float) -> np.ndarray:
    """Track direction (rad, CCW from east) at each fix from its neighbours (central chord, one-sided at the
    ends); NaN where they are less than `min_move_m` apart."""
    n = x_m.size
    yaw = np.full(n, np.nan)
    if n < 2:
        return yaw
    lo = np.maximum(np.arange(n) - 1, 0)
    hi = np.minimum(np.arange(n) + 1, n - 1)
    dx, dy = x_m[hi] - x_m[lo], y_m[hi] - y_m[lo]
    ok = np.hypot(dx, dy) >= min_move_m
    yaw[ok] = np.arctan2(dy[ok], dx[ok])
    return yaw


def _channel_sources(vehicle: Any) -> dict[str, tuple[str, str]]:
    """canonical channel -> (csv file name, column) from the map's `signal: <file stem>.<column>`."""
    source = getattr(vehicle, "source", SOURCE)
    if source != SOURCE:
        raise ValueError(f"vehicle {getattr(vehicle, 'name', '?')}: map source is {source!r}; the Udacity "
                         f"importer needs a `source: {SOURCE}` map whose signals are FILE.COLUMN")
    return {name: (f"{ch.message}.csv", ch.signal) for name, ch in vehicle.channels.items()}


def read_udacity_drive(
    path: str | Path,
    vehicle: Any,
    *,
    camera: str = "center_camera",
    bad_rows: Literal["skip", "error"] = "skip",
    course_min_move_m: float = 1.0,
    texts: Mapping[str, str] | None = None,
) -> UdacityDrive:
    """Read an export folder: every channel of the vehicle map (SI, via Channel.to_si), the `camera` frames
    of camera.csv and the GPS pose (ENU about the first fix). Missing required files raise.

    `texts` (file name -> content) stands in for the folder's files: a folder of ROS bags is read as the
    export `n2c udacity export` would make of it, text and all (udacity.rosbag_read.bag_csv_texts), so
    both give the same drive."""
    root = Path(path)
    if not root.is_dir():
        raise UdacityFormatError(f"{root}: not a directory; expected a udacity-driving-reader export folder "
                                 f"with {', '.join(UDACITY_COLUMNS)}")
    by_file: dict[str, list[tuple[str, str]]] = {}
    for name, (fname, col) in _channel_sources(vehicle).items():
        by_file.setdefault(fname, []).append((name, col))
    drive = UdacityDrive(path=root, channels={}, frames=None, pose=None, origin=None)

    def present(fname: str) -> bool:
        return (root / fname).is_file() if texts is None else fname in texts

    for fname, wanted in by_file.items():
        f = root / fname
        needed_by = [n for n, _ in wanted if vehicle.channels[n].required]
        if not present(fname):
            if needed_by:
                raise UdacityFormatError(
                    f"{root}: missing {fname}, needed for required channel(s) {needed_by} of vehicle "
                    f"{getattr(vehicle, 'name', '?')} (signal {fname[:-4]}.<column>)")
            drive.missing_files.append(fname)
            continue
        cols: dict[str, ColumnKind] = {"timestamp": "int", **{c: "float" for _, c in wanted}}
        df, rep = read_udacity_csv(f, cols, bad_rows=bad_rows,
                                   text=None if texts is None else texts[fname])
        drive.files[fname] = rep
        t = df["timestamp"].to_numpy().astype(np.int64, copy=False)
        for name, col in wanted:
            ch = vehicle.channels[name]
            drive.channels[name] = (t, np.asarray(ch.to_si(df[col].to_numpy()), dtype=np.float64))

    cam_file = root / "camera.csv"
    if present("camera.csv"):
        drive.frames, drive.files["camera.csv"] = camera_rows(
            cam_file, camera, bad_rows=bad_rows, text=None if texts is None else texts["camera.csv"])
    else:
        drive.missing_files.append("camera.csv")

    gps_file = root / "gps.csv"
    if present("gps.csv"):
        df, rep = read_udacity_csv(gps_file, {"timestamp": "int", "status": "int", "lat": "float",
                                              "long": "float", "alt": "float"},
                                   optional=("status", "alt"), bad_rows=bad_rows,
                                   text=None if texts is None else texts["gps.csv"])
        drive.files["gps.csv"] = rep
        lat, lon = df["lat"].to_numpy(), df["long"].to_numpy()
        alt = df["alt"].to_numpy() if "alt" in df.columns else np.zeros(df.height)
        ok = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt) & ~((lat == 0.0) & (lon == 0.0))
        if "status" in df.columns:
            ok &= df["status"].to_numpy() > NAVSAT_STATUS_NO_FIX
        drive.gps_no_fix = int(df.height - np.count_nonzero(ok))
        t = df["timestamp"].to_numpy()[ok]
        if t.size:
            order = np.argsort(t, kind="stable")
            t, lat, lon, alt = t[order], lat[ok][order], lon[ok][order], alt[ok][order]
            drive.origin = (float(lat[0]), float(lon[0]), float(alt[0]))
            enu = geodetic_to_enu(lat, lon, alt, drive.origin)
            x, y = enu[:, 0], enu[:, 1]
            yaw = course_over_ground(t, x, y, course_min_move_m)
            drive.yaw_unknown = int(np.count_nonzero(np.isnan(yaw)))
            drive.pose = (t.astype(np.int64), x, y, yaw)
    else:
        drive.missing_files.append("gps.csv")
    return drive


def udacity_timeline(
    path: str | Path,
    vehicle: Any,
    *,
    rate_hz: float,
    frame_tol_ns: int | None = None,
    camera: str = "center_camera",
    pose_stale_s: float = 1.5,
    bad_rows: Literal["skip", "error"] = "skip",
    course_min_move_m: float = 1.0,
    keep_invalid: bool = False,
    texts: Mapping[str, str] | None = None,
) -> tuple[pl.DataFrame, TimelineReport]:
    """A Udacity export folder -> (canonical timeline, TimelineReport), through `build_timeline`.

    `pose_stale_s` must exceed the GPS period (1 s on the MKZ); `frame_tol_ns` defaults to one grid
    period. The report's `notes` carry what reading the files found (bad rows with line numbers,
    missing optional files, GPS rows without a fix); `udacity_read` in the notes is the JSON summary.
    `texts`: the export's files in memory (read_udacity_drive; a folder of ROS bags).
    """
    drive = read_udacity_drive(path, vehicle, camera=camera, bad_rows=bad_rows,
                               course_min_move_m=course_min_move_m, texts=texts)
    frames_t = drive.frames["t_ns"].to_numpy() if drive.frames is not None else None
    frames_idx = drive.frames["index"].to_numpy() if drive.frames is not None else None
    df, report = build_timeline(drive.channels, vehicle, rate_hz=rate_hz, frames_t_ns=frames_t,
                                frames_index=frames_idx, frame_tol_ns=frame_tol_ns, pose=drive.pose,
                                pose_stale_s=pose_stale_s, values_are_si=True, keep_invalid=keep_invalid)
    for name, rep in drive.files.items():
        if rep.bad_rows:
            report.notes.append(f"{name}: skipped {rep.bad_rows} unparsable row(s) at line(s) "
                                f"{rep.bad_lines[:10]}{' ...' if rep.bad_rows > 10 else ''}")
    if drive.missing_files:
        report.notes.append(f"optional file(s) not present: {drive.missing_files}")
    if drive.gps_no_fix:
        report.notes.append(f"gps.csv: {drive.gps_no_fix} row(s) without a valid fix skipped")
    if drive.pose is not None:
        report.notes.append(f"pose: ENU about the first fix {drive.origin}; yaw = course over ground, "
                            f"unknown at {drive.yaw_unknown} of {drive.pose[0].size} fixes")
    report.notes.append("udacity_read " + json.dumps(drive.summary(), sort_keys=True))
    return df, report


# --------------------------------------------------------------------------------------------- frames


