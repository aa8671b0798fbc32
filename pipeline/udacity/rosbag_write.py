"""A Udacity export (udacity-driving-reader bagdump layout) -> Udacity-style ROS 1 bags, via `rosbags`.

Why: the bag reader (pipeline.udacity.rosbag_read) and the stages' bag input need bags to run on, and the real
Udacity bags are tens of GB; this writes any export (e.g. the simulator's data/sim/udacity/<drive>/) back
as the bags it would come from, so `n2c udacity export` of them gives the export's CSV values again.

Messages and topics are those of the Udacity Lincoln MKZ bags: the dbw_mkz driver's SteeringReport,
ThrottleReport, BrakeReport and GearReport, sensor_msgs Imu and NavSatFix, and per camera of camera.csv a
CompressedImage holding the export's JPEG bytes as they are (or, `raw_images`, a sensor_msgs/Image rgb8).
`DBW_MSGS`: the dbw_mkz_msgs definitions as of the 2016 drives, from the package's .msg files as
remembered, not copied from a real bag (only the field names bagdump reads matter to the reader, which
takes each bag's definitions from its connection records, where the writer puts them).
Field values are the CSV's (float32 fields rounded to float32: the CSV text of a float32 read back gives
the same float32, so the round trip is exact); the header stamp is the CSV `timestamp`.

Receive times: the header stamps, raised by whole nanoseconds where a stream's (or camera.csv's) stamps do
not strictly increase in file order, so that the reader, which merges by receive time, yields the rows in
the export's order. Bags: `<name>_000.bag`, `<name>_001.bag`, ... of `split_s` seconds of receive time each
(names sort in time order), or one `<name>.bag`.

Bad input raises `UdacityFormatError`, one line, and leaves the output folder as it was (it is built
beside and moved into place): a missing folder, steering.csv or camera.csv (the other CSVs are optional: a
missing one gives no topic, which the export writes header-only, as bagdump does), a row that does not
parse, a camera.csv image that is missing or (for `raw_images` / `image_size`) undecodable, an unknown
camera frame_id, a negative stamp.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.atomic import replace_dir_atomic
from pipeline.core.startup import lazy_import
from pipeline.udacity.export import NS_PER_S, UdacityFormatError, decode_jpeg_bytes, read_udacity_csv
from pipeline.udacity.rosbag_read import CAMERA_DIRS, DEFAULT_CAMERA_TOPICS, DEFAULT_TOPICS, RAW_JPEG_QUALITY

cv2 = lazy_import("cv2")

DBW_MSGS: dict[str, str] = {
    "dbw_mkz_msgs/msg/SteeringReport": """std_msgs/Header header
float32 steering_wheel_angle      # rad
float32 steering_wheel_angle_cmd  # rad
float32 steering_wheel_torque     # Nm
float32 speed                     # m/s
bool enabled
bool override
bool driver
bool fault_wdc
bool fault_bus1
bool fault_bus2
bool fault_calibration
bool fault_connector
""",
    "dbw_mkz_msgs/msg/WatchdogCounter": """uint8 source
uint8 NONE=0
uint8 OTHER_BRAKE=1
""",
    "dbw_mkz_msgs/msg/ThrottleReport": """std_msgs/Header header
float32 pedal_input   # Unitless, range 0.15 to 0.80
float32 pedal_cmd
float32 pedal_output
bool enabled
bool override
bool driver
dbw_mkz_msgs/WatchdogCounter watchdog_counter
bool fault_wdc
bool fault_ch1
bool fault_ch2
bool fault_connector
""",
    "dbw_mkz_msgs/msg/BrakeReport": """std_msgs/Header header
float32 pedal_input
float32 pedal_cmd
float32 pedal_output
float32 torque_input
float32 torque_cmd
float32 torque_output
bool boo_input
bool boo_cmd
bool boo_output
bool enabled
bool override
bool driver
dbw_mkz_msgs/WatchdogCounter watchdog_counter
bool fault_wdc
bool fault_ch1
bool fault_ch2
bool fault_boo
bool fault_connector
""",
    "dbw_mkz_msgs/msg/Gear": """uint8 gear
uint8 NONE=0
uint8 PARK=1
uint8 REVERSE=2
uint8 NEUTRAL=3
uint8 DRIVE=4
uint8 LOW=5
""",
    "dbw_mkz_msgs/msg/GearReport": """std_msgs/Header header
dbw_mkz_msgs/Gear state
dbw_mkz_msgs/Gear cmd
bool override
bool fault_bus
""",
}
# stream -> message type of its topic (DEFAULT_TOPICS)
STREAM_TYPES: dict[str, str] = {
    "steering": "dbw_mkz_msgs/msg/SteeringReport",
    "throttle": "dbw_mkz_msgs/msg/ThrottleReport",
    "brake": "dbw_mkz_msgs/msg/BrakeReport",
    "gear": "dbw_mkz_msgs/msg/GearReport",
    "imu": "sensor_msgs/msg/Imu",
    "gps": "sensor_msgs/msg/NavSatFix",
}
COMPRESSED_IMAGE, RAW_IMAGE = "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"
# stream -> (csv file, {csv column: (kind, message value key)}, optional columns with their default)
STREAM_CSV: dict[str, tuple[str, dict[str, tuple[str, str]], dict[str, Any]]] = {
    "steering": ("steering.csv", {"angle": ("float", "steering_wheel_angle"),
                                  "torque": ("float", "steering_wheel_torque"),
                                  "speed": ("float", "speed")}, {}),
    "throttle": ("throttle.csv", {"throttle_input": ("float", "pedal_input")}, {}),
    "brake": ("brake.csv", {"brake_input": ("float", "pedal_input")}, {}),
    "gear": ("gear.csv", {"gear_state": ("int", "state"), "gear_cmd": ("int", "cmd")}, {}),
    "imu": ("imu.csv", {"ax": ("float", "ax"), "ay": ("float", "ay"), "az": ("float", "az")}, {}),
    "gps": ("gps.csv", {"status": ("int", "status"), "service": ("int", "service"), "lat": ("float", "lat"),
                        "long": ("float", "lon"), "alt": ("float", "alt")},
            {"status": 0, "service": 1, "alt": 0.0}),  # older exports: seq,timestamp,latitude,longitude
}
JPEG_FORMAT = "jpeg"  # CompressedImage.format as image_transport's compressed plugin wrote it then


# --------------------------------------------------------------------------------------------- messages


def typestore(msgs: Mapping[str, str] = DBW_MSGS) -> Any:
    """The ROS 1 (noetic) typestore plus the message definitions `msgs` (name -> .msg text)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    for name, text in msgs.items():
        ts.register(get_types_from_msg(text, name))
    return ts


@functools.cache
def default_typestore() -> Any:
    """`typestore()` with the dbw_mkz definitions, built once."""
    return typestore()


def header(t_ns: int, frame_id: str = "", *, seq: int = 0, ts: Any = None) -> Any:
    """A std_msgs/Header stamped `t_ns` (epoch ns)."""
    T = (ts if ts is not None else default_typestore()).types
    return T["std_msgs/msg/Header"](seq=seq, stamp=T["builtin_interfaces/msg/Time"](
        sec=t_ns // NS_PER_S, nanosec=t_ns % NS_PER_S), frame_id=frame_id)


_ZEROS9 = np.zeros(9)


def _make(ts: Any, typ: str, kind: str, fields: Mapping[str, Any]) -> Any:
    """A `typ` message of the fields its definition in `ts` has (a definition lacking one of `fields` is
    built without it); a defined field whose value is None (not given in `v`) raises KeyError."""
    names = [n for n, _ in ts.fielddefs[typ][1]]
    missing = [n for n in names if fields.get(n, None) is None]
    if missing:
        raise KeyError(f"{kind}: no value for field(s) {missing} of {typ}")
    return ts.types[typ](**{n: fields[n] for n in names})


def report_message(kind: str, t_ns: int, v: Mapping[str, Any], *, ts: Any = None, seq: int = 0) -> Any:
    """The message of stream `kind` (steering, throttle, brake, gear, imu, gps) stamped `t_ns`; `v` holds
    what bagdump reads of it: steering_wheel_angle, steering_wheel_torque, speed | pedal_input | state,
    cmd | ax, ay, az | lat, lon, alt, status, service. The other fields get fixed plausible values."""
    ts = ts if ts is not None else default_typestore()
    T, h = ts.types, header(t_ns, seq=seq, ts=ts)
    no = dict.fromkeys(("enabled", "override", "fault_wdc", "fault_ch1", "fault_ch2", "fault_connector"),
                       False)
    if kind == "steering":
        return _make(ts, STREAM_TYPES[kind], kind, {
            "header": h, "steering_wheel_angle": v.get("steering_wheel_angle"),
            "steering_wheel_angle_cmd": 0.0, "steering_wheel_torque": v.get("steering_wheel_torque"),
            "speed": v.get("speed"), **no,
            "driver": False, "fault_bus1": False, "fault_bus2": False, "fault_calibration": False})
    if kind in ("throttle", "brake"):
        return _make(ts, STREAM_TYPES[kind], kind, {
            "header": h, "pedal_input": v.get("pedal_input"), "pedal_cmd": 0.2, "pedal_output": 0.3,
            "torque_input": 1.0, "torque_cmd": 2.0, "torque_output": 3.0, "boo_input": False,
            "boo_cmd": False, "boo_output": False, **no, "driver": True, "fault_boo": False,
            "watchdog_counter": T["dbw_mkz_msgs/msg/WatchdogCounter"](source=0)})
    if kind == "gear":
        G = T["dbw_mkz_msgs/msg/Gear"]
        return _make(ts, STREAM_TYPES[kind], kind, {"header": h, "state": G(gear=v["state"]),
                                                    "cmd": G(gear=v["cmd"]), "override": False,
                                                    "fault_bus": False})
    if kind == "imu":
        V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        return T["sensor_msgs/msg/Imu"](
            header=h, orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=_ZEROS9,
            angular_velocity=V3(x=0.0, y=0.0, z=0.0), angular_velocity_covariance=_ZEROS9,
            linear_acceleration=V3(x=v["ax"], y=v["ay"], z=v["az"]), linear_acceleration_covariance=_ZEROS9)
    if kind == "gps":
        return T["sensor_msgs/msg/NavSatFix"](
            header=h, status=T["sensor_msgs/msg/NavSatStatus"](status=v["status"], service=v["service"]),
            latitude=v["lat"], longitude=v["lon"], altitude=v["alt"], position_covariance=_ZEROS9,
            position_covariance_type=0)
    raise ValueError(f"unknown stream {kind!r}; known: {sorted(STREAM_TYPES)}")


def compressed_image(t_ns: int, frame_id: str, data: bytes, *, ts: Any = None, seq: int = 0,
                     fmt: str = JPEG_FORMAT) -> Any:
    """A sensor_msgs/CompressedImage holding `data` (the JPEG bytes, as recorded)."""
    ts = ts if ts is not None else default_typestore()
    return ts.types[COMPRESSED_IMAGE](header=header(t_ns, frame_id, seq=seq, ts=ts), format=fmt,
                                      data=np.frombuffer(data, np.uint8))


def raw_image(t_ns: int, frame_id: str, bgr: np.ndarray, *, ts: Any = None, seq: int = 0) -> Any:
    """A sensor_msgs/Image rgb8 of the BGR uint8 image `bgr` [H, W, 3] (the raw image_color topic)."""
    ts = ts if ts is not None else default_typestore()
    h, w = bgr.shape[:2]
    rgb = cv2.cvtColor(np.ascontiguousarray(bgr), cv2.COLOR_BGR2RGB)
    return ts.types[RAW_IMAGE](header=header(t_ns, frame_id, seq=seq, ts=ts), height=h, width=w,
                               encoding="rgb8", is_bigendian=0, step=w * 3, data=rgb.reshape(-1))


# ------------------------------------------------------------------------------------------ bag files


class SplitBagWriter:
    """Serialised messages in receive-time order -> `<stem>_000.bag`, `<stem>_001.bag`, ... one per `split_s`
    seconds of receive time after the first message (a window without messages gets no bag, the numbers
    stay consecutive), or one `<stem>.bag` when `split_s` is None. Connections are added per bag as their
    topic first appears in it, each with its definition from the typestore."""

    def __init__(self, out_dir: Path, stem: str, split_s: float | None, *, ts: Any = None,
                 digits: int = 3) -> None:
        if split_s is not None and not (split_s > 0 and np.isfinite(split_s)):
            raise ValueError(f"split_s must be a positive number of seconds, got {split_s!r}")
        self.out_dir, self.stem, self.digits = Path(out_dir), stem, digits
        self.split_ns = None if split_s is None else int(round(split_s * NS_PER_S))
        self.ts = ts if ts is not None else default_typestore()
        self.paths: list[Path] = []
        self._writer: Any = None
        self._conns: dict[str, Any] = {}
        self._t0: int | None = None
        self._window = -1

    def write(self, topic: str, msgtype: str, t_recv: int, raw: bytes | memoryview) -> None:
        """Append one serialised message received at `t_recv` ns (not before the previous one)."""
        from rosbags.rosbag1 import Writer

        if self._t0 is None:
            self._t0 = t_recv
        window = 0 if self.split_ns is None else (t_recv - self._t0) // self.split_ns
        if window != self._window:
            self._close_bag()
            name = (f"{self.stem}.bag" if self.split_ns is None
                    else f"{self.stem}_{len(self.paths):0{self.digits}d}.bag")
            self._writer = Writer(self.out_dir / name)
            self._writer.open()
            self.paths.append(self.out_dir / name)
            self._window = window
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.ts)
        self._writer.write(conn, t_recv, raw)

    def _close_bag(self) -> None:
        if self._writer is not None:
            self._writer.close()
        self._writer, self._conns = None, {}

    def close(self) -> list[Path]:
        """Close the open bag; the bags written, in time order."""
        self._close_bag()
        return list(self.paths)

    def __enter__(self) -> SplitBagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self._close_bag()


def receive_times(t_ns: np.ndarray) -> np.ndarray:
    """Receive stamps for rows in file order: the header stamps, raised by whole ns where needed so that
    they strictly increase (the reader's merge by receive time then keeps the file order)."""
    t = np.asarray(t_ns, dtype=np.int64)
    i = np.arange(t.size, dtype=np.int64)
    return np.maximum.accumulate(t - i) + i if t.size else t


# --------------------------------------------------------------------------------------------- export


def _read_streams(root: Path) -> dict[str, tuple[np.ndarray, dict[str, list[Any]]]]:
    """stream -> (header stamps, {message value key: values}) of each stream CSV present (steering.csv
    required), values in file order, float32 fields as float32."""
    out = {}
    for stream, (fname, cols, defaults) in STREAM_CSV.items():
        if not (root / fname).is_file():
            if stream == "steering":
                raise UdacityFormatError(f"{root}: missing steering.csv (a udacity-driving-reader export has "
                                         "steering.csv, camera.csv and center/*.jpg at least)")
            continue
        df, _ = read_udacity_csv(root / fname, {"timestamp": "int", **{c: k for c, (k, _) in cols.items()}},
                                 optional=tuple(defaults), bad_rows="error")
        f32 = STREAM_TYPES[stream].startswith("dbw_mkz")  # the reports' float fields are float32
        vals: dict[str, list[Any]] = {}
        for col, (kind, key) in cols.items():
            if col not in df.columns:
                vals[key] = [defaults[col]] * df.height
                continue
            a = df[col].to_numpy()
            vals[key] = (a.astype(np.float32) if f32 and kind == "float" else a).tolist()
        out[stream] = (_stamps(df["timestamp"].to_numpy(), root / fname), vals)
    return out


def _stamps(t: np.ndarray, path: Path) -> np.ndarray:
    t = t.astype(np.int64, copy=False)
    if t.size and int(t.min()) < 0:
        raise UdacityFormatError(f"{path}: negative timestamp {int(t.min())} (expected epoch ns)")
    return t


def _read_camera(root: Path) -> tuple[np.ndarray, list[str], list[str]]:
    """camera.csv: (stamps, frame ids, file names), in file order; a frame_id must name a camera."""
    if not (root / "camera.csv").is_file():
        raise UdacityFormatError(f"{root}: missing camera.csv (the camera rows: timestamp,width,height,"
                                 "frame_id,filename)")
    df, _ = read_udacity_csv(root / "camera.csv", {"timestamp": "int", "frame_id": "str", "filename": "str"},
                             bad_rows="error")
    ids = df["frame_id"].to_list()
    unknown = sorted(set(ids) - set(CAMERA_DIRS))
    if unknown:
        raise UdacityFormatError(f"{root / 'camera.csv'}: unknown frame_id {unknown[0]!r}; known: "
                                 f"{', '.join(CAMERA_DIRS)}")
    return _stamps(df["timestamp"].to_numpy(), root / "camera.csv"), ids, df["filename"].to_list()


def _image_message(root: Path, row: int, t_ns: int, frame_id: str, fname: str, *, raw: bool,
                   size: tuple[int, int] | None, ts: Any) -> Any:
    """The camera message of camera.csv row `row`: the JPEG as it is, or decoded (resized / raw)."""
    path = root / fname
    try:
        data = path.read_bytes()
    except OSError as exc:
        why = "no such file" if isinstance(exc, FileNotFoundError) else exc.strerror or str(exc)
        raise UdacityFormatError(f"{root / 'camera.csv'} row {row}: {fname}: {why}") from None
    if not raw and size is None:
        return compressed_image(t_ns, frame_id, data, ts=ts, seq=row)
    img, why = decode_jpeg_bytes(data)
    if img is None:
        raise UdacityFormatError(f"{path}: cannot decode the JPEG ({why}); needed for "
                                 f"{'raw images' if raw else 'resizing'}")
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        shrink = size[0] <= img.shape[1] and size[1] <= img.shape[0]
        img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        if not raw:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, RAW_JPEG_QUALITY])
            if not ok:
                raise UdacityFormatError(f"{path}: JPEG encoding of the resized image failed")
            return compressed_image(t_ns, frame_id, buf.tobytes(), ts=ts, seq=row)
    return raw_image(t_ns, frame_id, img, ts=ts, seq=row)


def write_udacity_bags(
    export_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    split_s: float | None = None,
    raw_images: bool = False,
    image_size: tuple[int, int] | None = None,
    name: str | None = None,
    progress: Callable[[int], None] | None = None,
    on_total: Callable[[int], None] | None = None,
) -> list[Path]:
    """An export folder (bagdump layout) -> its Udacity ROS 1 bags in `out_dir` (replaced atomically), named
    `<name>_000.bag` ... per `split_s` seconds (`<name>.bag` if None; name: the export folder's).

    Cameras: the JPEGs as CompressedImage, as recorded; `raw_images`: sensor_msgs/Image rgb8 instead;
    `image_size` (W, H) resizes (re-encoded JPEG quality 95 when compressed). `on_total(n)` gets the message
    count first, `progress(1)` each message written. Returns the bags in time order. Bad input:
    UdacityFormatError (the export) or ValueError (split_s, image_size), one line, `out_dir` untouched."""
    root = Path(export_dir)
    if not root.is_dir():
        raise UdacityFormatError(f"{root}: no such folder (expected a udacity-driving-reader export)")
    if split_s is not None and not (split_s > 0 and np.isfinite(split_s)):
        raise ValueError(f"split_s must be a positive number of seconds, got {split_s!r}")
    if image_size is not None and (len(image_size) != 2 or min(image_size) < 1):
        raise ValueError(f"image_size must be (width, height) >= 1, got {image_size!r}")
    streams = _read_streams(root)
    cam_t, cam_ids, cam_files = _read_camera(root)
    # one global receive-time order over every stream and camera.csv (ties: the order of `parts`)
    parts = [(s, receive_times(t)) for s, (t, _) in streams.items()] + [("camera", receive_times(cam_t))]
    recv = np.concatenate([r for _, r in parts])
    which = np.concatenate([np.full(r.size, k, np.int16) for k, (_, r) in enumerate(parts)])
    rows = np.concatenate([np.arange(r.size) for _, r in parts])
    order = np.argsort(recv, kind="stable")
    if on_total is not None:
        on_total(int(order.size))
    span = int(recv.max() - recv.min()) if recv.size else 0
    n_bags = 1 if split_s is None else span // int(round(split_s * NS_PER_S)) + 1  # at most; for the digits
    ts = default_typestore()
    image_type = RAW_IMAGE if raw_images else COMPRESSED_IMAGE
    image_topic = {c: t[1 if raw_images else 0] for c, t in DEFAULT_CAMERA_TOPICS.items()}

    def messages() -> Iterator[tuple[str, str, int, Any]]:
        for k in order.tolist():
            stream, row = parts[which[k]][0], int(rows[k])
            if stream == "camera":
                msg = _image_message(root, row, int(cam_t[row]), cam_ids[row], cam_files[row],
                                     raw=raw_images, size=image_size, ts=ts)
                yield image_topic[cam_ids[row]], image_type, int(recv[k]), msg
                continue
            t, vals = streams[stream]
            msg = report_message(stream, int(t[row]), {key: v[row] for key, v in vals.items()}, ts=ts,
                                 seq=row)
            yield DEFAULT_TOPICS[stream], STREAM_TYPES[stream], int(recv[k]), msg

    def build(tmp: Path) -> list[Path]:
        with SplitBagWriter(tmp, name or root.resolve().name, split_s, ts=ts,
                            digits=max(3, len(str(n_bags - 1)))) as w:
            for topic, msgtype, t_recv, msg in messages():
                w.write(topic, msgtype, t_recv, ts.serialize_ros1(msg, msgtype))
                if progress is not None:
                    progress(1)
            names = [p.name for p in w.close()]
        return [Path(out_dir) / n for n in names]

    return replace_dir_atomic(out_dir, build)
