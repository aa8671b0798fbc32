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

Camera frames (`udacity_frames`): the JPEGs of one camera, in camera.csv row order, decoded with cv2 and
stored as frame shards (pipeline.video.codec) under the same frame index as the timeline's `frame` column; a
missing or undecodable JPEG is a dropped frame, counted in a video-report-like summary.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.timeline.resample import TimelineReport, build_timeline
from pipeline.udacity.format import CAMERA_FRAME_IDS as CAMERA_FRAME_IDS
from pipeline.udacity.format import COLUMN_ALIASES, SOURCE, UDACITY_COLUMNS
from pipeline.udacity.format import UDACITY_SIGNAL_UNITS as UDACITY_SIGNAL_UNITS
from pipeline.udacity.geodesy import geodetic_to_enu
from pipeline.video.frame_store import ShardIndex, write_frame_shards

cv2 = lazy_import("cv2")  # on first use: a stage process imports this module before its work
pl = lazy_import("polars")

# --------------------------------------------------------------------------------------------- format

# the export's layout lives in pipeline.udacity.format (shared with vehicle.signal_map); re-exported here

NAVSAT_STATUS_NO_FIX = -1  # sensor_msgs/NavSatStatus: -1 no fix, 0 fix, 1 SBAS, 2 GBAS
NS_PER_S = 1_000_000_000


class UdacityFormatError(ValueError):
    """A Udacity export folder or CSV that cannot be read; the message names the file (and line)."""


# -------------------------------------------------------------------------------------------- reading


@dataclass
class FileReport:
    """What reading one CSV of the export found."""

    path: str
    rows: int = 0  # data rows in the file (lines after the header, empty lines included)
    rows_used: int = 0
    bad_rows: int = 0  # rows skipped because they did not parse
    bad_lines: list[int] = field(default_factory=list)  # 1-based line numbers (header = line 1), first 100
    columns: list[str] = field(default_factory=list)  # the header as found


MAX_BAD_LINES_SHOWN = 100
ColumnKind = Literal["int", "float", "str"]
_POLARS_KIND = {"int": "Int64", "float": "Float64"}  # polars dtype names


def read_udacity_csv(
    path: str | Path,
    columns: Mapping[str, ColumnKind],
    *,
    optional: Sequence[str] = (),
    bad_rows: Literal["skip", "error"] = "skip",
    text: str | None = None,
) -> tuple[pl.DataFrame, FileReport]:
    """Read the named columns of one export CSV (typed int64 / float64 / str), vectorised.

    The header decides where each column is (extra columns are ignored; the file's aliases, e.g. gps
    `latitude`, are accepted; `optional` columns may be absent). Rows with the wrong number of fields or
    a value that does not parse are skipped and counted with their line numbers, or raise with
    `bad_rows="error"`. The result has a `_row` column: the data-row position (0-based) in the file.
    `text`: the file's content, already in memory (the export a drive folder of ROS bags would give,
    pipeline.udacity.rosbag_read); `path` then only names it.
    """
    path = Path(path)
    if bad_rows not in ("skip", "error"):
        raise ValueError(f"bad_rows must be 'skip' or 'error', got {bad_rows!r}")
    if text is None:
        try:
            text = path.read_bytes().decode("utf-8", errors="replace")
        except FileNotFoundError:
            raise UdacityFormatError(f"{path}: file does not exist") from None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()  # the final newline
    if not lines or not lines[0].strip():
        raise UdacityFormatError(f"{path}: empty file, expected a header line "
                                 f"{','.join(UDACITY_COLUMNS.get(path.name, tuple(columns)))}")
    header = [h.strip() for h in lines[0].rstrip("\r").split(",")]
    aliases = COLUMN_ALIASES.get(path.name, {})
    names = [aliases.get(h, h) for h in header]
    columns = {c: k for c, k in columns.items() if c in names or c not in optional}
    missing = [c for c in columns if c not in names]
    if missing:
        raise UdacityFormatError(f"{path}: header {lines[0].rstrip()!r} lacks column(s) {missing}; "
                                 "a udacity-driving-reader export has "
                                 f"{','.join(UDACITY_COLUMNS.get(path.name, ()))}")
    report = FileReport(path=str(path), rows=len(lines) - 1, columns=header)
    body = pl.Series("line", lines[1:], dtype=pl.String).str.strip_suffix("\r")
    parts = body.str.split(",")
    bad = (parts.list.len() != len(header)).to_numpy()
    out: dict[str, pl.Series] = {"_row": pl.Series("_row", np.arange(len(body), dtype=np.int64))}
    for col, kind in columns.items():
        raw = parts.list.get(names.index(col), null_on_oob=True).str.strip_chars()
        if kind == "str":
            vals = raw
        else:
            vals = raw.cast(getattr(pl, _POLARS_KIND[kind]), strict=False)
            bad |= vals.is_null().to_numpy()
        out[col] = vals
    bad_idx = np.flatnonzero(bad)
    if bad_idx.size and bad_rows == "error":
        i = int(bad_idx[0])
        raise UdacityFormatError(
            f"{path}:{i + 2}: cannot parse {lines[i + 1]!r}: expected {len(header)} comma-separated fields "
            f"({','.join(header)}) with an integer ns timestamp and numeric values "
            f"({bad_idx.size} bad row(s) in the file)")
    keep = ~bad
    df = pl.DataFrame(out).filter(pl.Series(keep)) if bad_idx.size else pl.DataFrame(out)
    report.bad_rows = int(bad_idx.size)
    report.bad_lines = (bad_idx[:MAX_BAD_LINES_SHOWN] + 2).tolist()
    report.rows_used = df.height
    return df, report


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


def camera_rows(
    camera_csv: str | Path, camera: str = "center_camera", *, bad_rows: Literal["skip", "error"] = "skip",
    text: str | None = None,
) -> tuple[pl.DataFrame, FileReport]:
    """The rows of one camera in camera.csv, in file order: index (the 0-based data-row position in the
    whole file, i.e. the frame number; skipped bad rows keep the others' positions), t_ns, width, height,
    frame_id, filename. `text`: the file's content if already in memory (read_udacity_csv)."""
    df, rep = read_udacity_csv(camera_csv, {"timestamp": "int", "width": "int", "height": "int",
                                            "frame_id": "str", "filename": "str"}, bad_rows=bad_rows,
                               text=text)
    frames = df.rename({"_row": "index", "timestamp": "t_ns"})
    return frames.filter(pl.col("frame_id") == camera).select(
        "index", "t_ns", "width", "height", "frame_id", "filename"), rep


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

MAX_DROPPED_SHOWN = 100
_JPEG_SOI, _JPEG_SOS, _JPEG_EOI = b"\xff\xd8", b"\xff\xda", b"\xff\xd9"


def load_jpeg(path: str | Path) -> tuple[np.ndarray | None, str]:
    """One export JPEG -> (BGR uint8 image, '') or (None, reason): 'missing', 'unreadable: ...',
    'not a JPEG', 'truncated' (no end-of-image marker after the last scan: some libjpeg/OpenCV builds
    return a grey-filled partial image for it without failing) or 'undecodable'."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return None, "missing"
    except OSError as e:
        return None, f"unreadable: {e.strerror or e}"
    return decode_jpeg_bytes(data)


def decode_jpeg_bytes(data: bytes) -> tuple[np.ndarray | None, str]:
    """JPEG bytes (a file, or a CompressedImage's data) -> (BGR uint8 image, '') or (None, reason) as
    `load_jpeg`."""
    if not data.startswith(_JPEG_SOI):
        return None, "not a JPEG"
    # 0xFF inside entropy-coded data is stuffed (FF 00), so FF DA / FF D9 there are always markers
    sos = data.rfind(_JPEG_SOS)
    if sos < 0 or data.find(_JPEG_EOI, sos) < 0:
        return None, "truncated"
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        return None, "undecodable"
    return img, ""


def _index_ranges(frames: np.ndarray, lost: np.ndarray) -> list[list[int]]:
    """Runs of consecutive lost positions (in the camera's own frame order) as inclusive [first, last]
    frame numbers."""
    pos = np.flatnonzero(lost)
    if not pos.size:
        return []
    brk = np.flatnonzero(np.diff(pos) != 1)
    starts, ends = np.concatenate([[0], brk + 1]), np.concatenate([brk, [pos.size - 1]])
    return [[int(frames[pos[a]]), int(frames[pos[b]])] for a, b in zip(starts, ends, strict=True)]


def udacity_frames(
    drive_dir: str | Path,
    out_dir: str | Path,
    *,
    size: tuple[int, int] | None = None,
    shard_frames: int = 2048,
    camera: str = "center_camera",
    bad_rows: Literal["skip", "error"] = "skip",
    workers: int = 1,
) -> tuple[ShardIndex, dict[str, Any]]:
    """The JPEGs of one camera of an export folder -> frame shards (pipeline.video.codec) + a video report.

    Frame number = the 0-based data row of camera.csv (the timeline's `frame`), t_ns = its timestamp.
    Images are resized to `size` = (W, H) (None: as stored). A missing, unreadable, truncated or
    undecodable JPEG is a dropped frame: counted, listed (first MAX_DROPPED_SHOWN with the reason) and
    its frame number left out of the shards, never an exception. The report has the keys of
    `VideoReport.to_dict` (what `pipeline.quality.video_quality` reads; `dropped_ranges` are runs of
    consecutive frames of this camera, as inclusive frame numbers) and is stored in the index metadata
    under "video". `workers` > 1 decodes in that many threads (cv2 releases the GIL), in order.
    (A folder of ROS bags: pipeline.udacity.rosbag_read.bag_udacity_frames, same frame numbers and keys.)
    """
    root = Path(drive_dir)
    cam_csv = root / "camera.csv"
    if not cam_csv.is_file():
        raise UdacityFormatError(f"{root}: missing camera.csv, needed for the {camera} frames")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    rows, csv_rep = camera_rows(cam_csv, camera, bad_rows=bad_rows)
    if rows.height == 0 and csv_rep.rows_used:
        ids = read_udacity_csv(cam_csv, {"frame_id": "str"})[0]["frame_id"].unique().sort()
        raise UdacityFormatError(f"{cam_csv}: no rows of camera {camera!r}; frame_id values present: "
                                 f"{ids.to_list()[:10]}")
    frames = rows["index"].to_numpy()
    t_ns = rows["t_ns"].to_numpy()
    files = rows["filename"].to_list()
    n = len(files)
    lost = np.zeros(n, dtype=bool)
    reasons: list[dict[str, Any]] = []
    size_mismatch = 0
    csv_w, csv_h = rows["width"].to_numpy(), rows["height"].to_numpy()

    def decoded() -> Iterator[tuple[int, np.ndarray]]:
        nonlocal size_mismatch
        chunk = 64 * workers  # bounded look-ahead: at most one chunk of decoded images in memory
        with ThreadPoolExecutor(max_workers=workers) if workers > 1 else nullcontext() as ex:
            for c0 in range(0, n, chunk):
                paths = [root / f for f in files[c0:c0 + chunk]]
                results = list(ex.map(load_jpeg, paths)) if ex is not None else [load_jpeg(p) for p in paths]
                for k, (img, why) in enumerate(results, start=c0):
                    if img is None:
                        lost[k] = True
                        if len(reasons) < MAX_DROPPED_SHOWN:
                            reasons.append({"frame": int(frames[k]), "file": files[k], "reason": why})
                        continue
                    if img.shape[1] != csv_w[k] or img.shape[0] != csv_h[k]:
                        size_mismatch += 1
                    yield int(frames[k]), img

    report: dict[str, Any] = {"path": str(cam_csv), "opened": True, "camera": camera}

    def finish() -> dict[str, Any]:
        dropped = int(lost.sum())
        span_s = (int(t_ns[-1]) - int(t_ns[0])) / NS_PER_S if n > 1 else 0.0
        notes = []
        if dropped:
            kinds = sorted({r["reason"].split(":")[0] for r in reasons})
            notes.append(f"{dropped} of {n} {camera} JPEG(s) dropped ({', '.join(kinds)})")
        if csv_rep.bad_rows:
            notes.append(f"camera.csv: skipped {csv_rep.bad_rows} unparsable row(s) at line(s) "
                         f"{csv_rep.bad_lines[:10]}{' ...' if csv_rep.bad_rows > 10 else ''}")
        if size_mismatch:
            notes.append(f"{size_mismatch} image(s) differ from camera.csv's width x height")
        report.update({
            "frames_decoded": n - dropped,
            "frames_expected": n,
            "container_frames": None,
            "fps": (n - 1) / span_s if span_s > 0 else None,
            "width": int(csv_w[0]) if n else None,
            "height": int(csv_h[0]) if n else None,
            "dropped": dropped,
            "dropped_ranges": _index_ranges(frames, lost),
            "dropped_frames": list(reasons),
            "out_of_order": int(np.count_nonzero(np.diff(t_ns) <= 0)) if n > 1 else 0,
            "beyond_expected": 0,
            "size_mismatch": size_mismatch,
            "camera_csv_bad_rows": csv_rep.bad_rows,
            "notes": notes,
        })
        return {"video": report, "source_drive": str(root), "camera": camera}

    times = pl.DataFrame({"frame": frames.astype(np.int64), "t_ns": t_ns.astype(np.int64)})
    index = write_frame_shards(decoded(), out_dir, size=size, shard_frames=shard_frames, frame_times=times,
                               extra_meta=finish)
    return index, report
