"""Udacity ROS 1 bags (dbw_mkz driver + cameras) read with `rosbags`, no ROS install: the bagdump export
layout, the stages' bag input, the camera frames.

Why: the Udacity data are published as ROS 1 bags (CH2/HMB drives, 3-40 GB, several bags per drive);
udacity-driving-reader's bagdump.py needs ROS in Docker to turn them into the CSVs that udacity.bagdump
reads. This module reads the bags itself and yields exactly what bagdump writes.

Messages are deserialised with the definitions stored in the bag's own connection records (the `rosbags`
typestore is built from them), so dbw_mkz_msgs need not be installed and no field offset is hard-coded;
fields are looked up by name (`STREAM_FIELDS`) and checked against each definition before anything is
read. Topics (`topics`, `camera_topics`) and the stamp (`stamp`: the message header stamp, as bagdump, or
the bag's receive time) are `BagOptions`, i.e. params.

Streaming: messages are read chunk by chunk in receive-time order; several bags of one drive (`*.bag` of a
folder, sorted by name) are merged in receive-time order (ties: the earlier bag first). Only the index
entries of the wanted topics are kept (rosbags keeps one entry per message: memory grows with the number
of wanted messages, ~0.2 kB each, not with the bag's bytes). Images are decoded in a thread pool (cv2
releases the GIL) with a bounded look-ahead, results taken in order.

Rows: the CSV rows of a stream are its messages in that merged order; camera.csv has one row per message of
every camera topic (filename `<left|center|right>/<stamp>.jpg`), so the frame number (the 0-based
camera.csv row, the timeline's `frame`) is the same whether a stage reads the bags or their export. A
compressed JPEG is written as recorded (as bagdump does, no re-encoding); a raw sensor_msgs/Image
(rgb8, bgr8, mono8, bayer_*8) is converted with OpenCV and written as JPEG quality 95 (cv2's default, as
bagdump's cv2.imwrite). An image that fails to decode keeps its row (width, height 0; for a JPEG the
recorded bytes are still written) and is counted: the frames stage drops and reports it like the CSV path.

Bad input raises `RosbagFormatError` (a UdacityFormatError), one line, before any output is made: a bag
without an index or cut short, a missing required topic (listing the topics the bags hold), a definition
lacking a mapped field.
"""

from __future__ import annotations

import heapq
import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.atomic import replace_dir_atomic
from pipeline.core.startup import lazy_import
from pipeline.udacity.export import NS_PER_S, UdacityFormatError, decode_jpeg_bytes
from pipeline.udacity.format import UDACITY_COLUMNS, csv_text, pandas_datetime_str, py2_float_str

cv2 = lazy_import("cv2")

# stream -> (csv file, {csv column: message field path}): what bagdump.py reads from each message
STREAM_FIELDS: dict[str, tuple[str, dict[str, str]]] = {
    "steering": ("steering.csv", {"angle": "steering_wheel_angle", "torque": "steering_wheel_torque",
                                  "speed": "speed"}),
    "throttle": ("throttle.csv", {"throttle_input": "pedal_input"}),
    "brake": ("brake.csv", {"brake_input": "pedal_input"}),
    "gear": ("gear.csv", {"gear_state": "state.gear", "gear_cmd": "cmd.gear"}),
    "imu": ("imu.csv", {"ax": "linear_acceleration.x", "ay": "linear_acceleration.y",
                        "az": "linear_acceleration.z"}),
    "gps": ("gps.csv", {"status": "status.status", "service": "status.service", "lat": "latitude",
                        "long": "longitude", "alt": "altitude"}),
}
FILE_STREAM = {f: s for s, (f, _) in STREAM_FIELDS.items()}
INT_COLUMNS = frozenset({"gear_state", "gear_cmd", "status", "service"})
DEFAULT_TOPICS: dict[str, str] = {
    "steering": "/vehicle/steering_report",
    "throttle": "/vehicle/throttle_report",
    "brake": "/vehicle/brake_report",
    "gear": "/vehicle/gear_report",
    "imu": "/vehicle/imu/data_raw",
    "gps": "/vehicle/gps/fix",
}
# camera -> topics tried in order (the first the bags hold is read): compressed JPEG, then raw
DEFAULT_CAMERA_TOPICS: dict[str, tuple[str, ...]] = {
    cam: (f"/{cam}/image_color/compressed", f"/{cam}/image_color")
    for cam in ("left_camera", "center_camera", "right_camera")
}
CAMERA_DIRS = {"left_camera": "left", "center_camera": "center", "right_camera": "right"}
STAMPS = ("header", "receive")
RAW_JPEG_QUALITY = 95  # cv2.imwrite's default, what bagdump's cv2.imwrite of a raw image gives
IMAGE_FIELDS = {"sensor_msgs/msg/CompressedImage": ("header.stamp", "header.frame_id", "format", "data"),
                "sensor_msgs/msg/Image": ("header.stamp", "header.frame_id", "height", "width", "encoding",
                                          "step", "data")}
# ROS encoding -> cv2 conversion to BGR (cv_bridge's table: OpenCV names Bayer patterns one pixel later)
_RAW_CONVERSIONS = {
    "bgr8": None, "rgb8": "COLOR_RGB2BGR", "mono8": "COLOR_GRAY2BGR", "8UC1": "COLOR_GRAY2BGR",
    "bgra8": "COLOR_BGRA2BGR", "rgba8": "COLOR_RGBA2BGR",
    "bayer_rggb8": "COLOR_BayerBG2BGR", "bayer_bggr8": "COLOR_BayerRG2BGR",
    "bayer_gbrg8": "COLOR_BayerGR2BGR", "bayer_grbg8": "COLOR_BayerGB2BGR",
}
_CHANNELS = {"bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4}
INDEX_ENTRY_BYTES = 200  # rosbags' in-memory index: ~ one named tuple of three ints per wanted message


class RosbagFormatError(UdacityFormatError):
    """A bag that cannot be read as a Udacity drive; the message is one line naming the bag (and topic)."""


@dataclass(frozen=True)
class BagOptions:
    """Which topics hold which stream and which stamp the CSV `timestamp` column takes.

    `stamp`: "header" (the message header stamp, as udacity-driving-reader) or "receive" (the bag's record
    time, for recordings whose header stamps are unset). `workers`: image-decoding threads."""

    topics: Mapping[str, str] = field(default_factory=lambda: dict(DEFAULT_TOPICS))
    camera_topics: Mapping[str, Sequence[str]] = field(default_factory=lambda: dict(DEFAULT_CAMERA_TOPICS))
    stamp: str = "header"
    workers: int = max(1, min(4, os.cpu_count() or 1))

    def __post_init__(self) -> None:
        if self.stamp not in STAMPS:
            raise ValueError(f"stamp must be one of {STAMPS}, got {self.stamp!r}")
        unknown = sorted(set(self.topics) - set(STREAM_FIELDS))
        if unknown:
            raise ValueError(f"unknown stream(s) {unknown} in topics; known: {sorted(STREAM_FIELDS)}")
        unknown = sorted(set(self.camera_topics) - set(CAMERA_DIRS))
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown}; known: {sorted(CAMERA_DIRS)}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")

    @classmethod
    def from_params(cls, p: Mapping[str, Any] | None) -> BagOptions:
        """From a params.yaml section (`udacity_bags`: stamp, topics, camera_topics, workers); missing
        keys keep the defaults, `topics` entries override the default per stream."""
        p = dict(p or {})
        kw: dict[str, Any] = {}
        if "topics" in p:
            kw["topics"] = {**DEFAULT_TOPICS, **p["topics"]}
        if "camera_topics" in p:
            kw["camera_topics"] = {**DEFAULT_CAMERA_TOPICS,
                                   **{k: (v,) if isinstance(v, str) else tuple(v)
                                      for k, v in p["camera_topics"].items()}}
        for k in ("stamp", "workers"):
            if k in p:
                kw[k] = p[k]
        return cls(**kw)


# ------------------------------------------------------------------------------------------ bag files


def find_bags(inputs: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """The .bag files of `inputs` (files as given, folders -> their *.bag sorted by name), duplicates
    dropped; a one-line error for a missing input or when there is no bag."""
    out: list[Path] = []
    for p in map(Path, inputs):
        if p.is_dir():
            found = sorted(p.glob("*.bag"))
            if not found:
                raise RosbagFormatError(f"{p}: no *.bag file in the folder")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise RosbagFormatError(f"{p}: no such file or folder")
    seen: set[Path] = set()
    return [p for p in out if not (p.resolve() in seen or seen.add(p.resolve()))]


def is_bag_drive(path: str | os.PathLike[str]) -> bool:
    """A drive folder holding ROS bags instead of an export (*.bag and no steering.csv)."""
    p = Path(path)
    return p.is_dir() and not (p / "steering.csv").exists() and any(p.glob("*.bag"))


def _reader_class():
    """rosbags' ROS 1 reader, keeping the index entries of the wanted topics only (a subclass made on first
    use: `rosbags` is imported when a bag is read)."""
    from collections import defaultdict

    from rosbags.rosbag1 import Reader

    class _WantedReader(Reader):
        def __init__(self, path: Path, wanted_topics: frozenset[str]) -> None:
            super().__init__(path)
            self.wanted_topics = wanted_topics
            self._keep: set[int] | None = None

        def read_index_data(self, pos: int, indexes: dict) -> None:  # noqa: D102 (rosbags' hook)
            if self._keep is None:
                self._keep = {c.id for c in self.connections if c.topic in self.wanted_topics}
            scratch: dict = defaultdict(list)
            super().read_index_data(pos, scratch)
            for conn, entries in scratch.items():
                if conn in self._keep:
                    indexes[conn].extend(entries)

    return _WantedReader


def _open_error(path: Path, exc: BaseException) -> RosbagFormatError:
    msg = _first_line(exc)
    if "not indexed" in msg:
        return RosbagFormatError(f"{path}: the bag has no index (recording not closed cleanly?); run "
                                 "`rosbag reindex` on it")
    return RosbagFormatError(f"{path}: not a readable ROS 1 bag, or cut short ({msg})")


@dataclass
class _Source:
    """One thing read: a stream (steering, ...) or a camera, from one topic."""

    kind: str  # "stream" | "camera"
    name: str  # stream or camera name
    topic: str
    msgtype: str


class BagSet:
    """Several bags of one drive, opened together: topics resolved, definitions checked, messages merged.

    `streams` / `cameras`: what to read; those in `required` must be present (cameras: any one of
    `cameras` when "camera" is in `required`)."""

    def __init__(self, paths: Sequence[Path], opts: BagOptions, *, streams: Iterable[str] = (),
                 cameras: Iterable[str] = (), required: Iterable[str] = ()) -> None:
        self.paths = [Path(p) for p in paths]
        self.opts = opts
        self.want_streams = [s for s in streams if s in opts.topics]
        self.want_cameras = [c for c in cameras if c in opts.camera_topics]
        self.required = set(required)
        self.readers: list[Any] = []
        self.sources: dict[str, _Source] = {}  # topic -> source
        self.typestore: Any = None

    def __enter__(self) -> BagSet:
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close every opened reader."""
        for r in self.readers:
            try:
                r.close()
            except Exception:  # noqa: S110 - a reader that failed to open has nothing to close
                pass
        self.readers = []

    def _open(self) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        wanted = {self.opts.topics[s] for s in self.want_streams}
        wanted |= {t for c in self.want_cameras for t in self.opts.camera_topics[c]}
        cls = _reader_class()
        for p in self.paths:
            r = cls(p, frozenset(wanted))
            try:
                r.open()
            except Exception as exc:  # rosbags raises ReaderError, struct.error, AssertionError, ...
                raise _open_error(p, exc) from None
            self.readers.append(r)
        present: dict[str, str] = {}
        defs: dict[str, tuple[str, str, str]] = {}  # msgtype -> (md5, definition, bag)
        for r in self.readers:
            for c in r.connections:
                present.setdefault(c.topic, c.msgtype)
        for s in self.want_streams:
            t = self.opts.topics[s]
            if t in present:
                self.sources[t] = _Source("stream", s, t, present[t])
            elif s in self.required:
                raise RosbagFormatError(self._missing(f"topic {t} ({STREAM_FIELDS[s][0]})", present))
        for cam in self.want_cameras:
            t = next((t for t in self.opts.camera_topics[cam] if t in present), None)
            if t is not None:
                self.sources[t] = _Source("camera", cam, t, present[t])
        if "camera" in self.required and not any(s.kind == "camera" for s in self.sources.values()):
            cams = [t for c in self.want_cameras for t in self.opts.camera_topics[c]]
            raise RosbagFormatError(self._missing(f"camera topic (any of {', '.join(cams)})", present))
        typs: dict[str, Any] = {}
        for r in self.readers:
            for c in r.connections:
                if c.topic not in self.sources:
                    continue
                if not c.msgdef.data.strip():
                    raise RosbagFormatError(f"{r.path}: topic {c.topic} ({c.msgtype}) has no message "
                                            "definition in its connection record")
                seen = defs.get(c.msgtype)
                if seen and seen[0] != c.digest:
                    raise RosbagFormatError(f"{r.path}: {c.msgtype} is defined differently (md5 {c.digest}) "
                                            f"than in {seen[2]} (md5 {seen[0]})")
                defs[c.msgtype] = (c.digest, c.msgdef.data, str(r.path))
                try:
                    typs.update(get_types_from_msg(c.msgdef.data, c.msgtype))
                except Exception as exc:
                    raise RosbagFormatError(f"{r.path}: topic {c.topic}: message definition of {c.msgtype} "
                                            f"does not parse ({_first_line(exc)})") from None
        store = get_typestore(Stores.EMPTY)
        store.register(typs)
        self.typestore = store
        for src in self.sources.values():
            paths = (IMAGE_FIELDS.get(src.msgtype) if src.kind == "camera"
                     else ["header.stamp", *STREAM_FIELDS[src.name][1].values()])
            if src.kind == "camera" and paths is None:
                raise RosbagFormatError(f"topic {src.topic}: type {src.msgtype}, expected "
                                        f"sensor_msgs/CompressedImage or sensor_msgs/Image")
            if self.opts.stamp == "receive":
                paths = [p for p in paths if p != "header.stamp"]
            for fp in paths:
                self._check_field(src, fp)

    def _missing(self, what: str, present: Mapping[str, str]) -> str:
        names = ", ".join(p.name for p in self.paths)
        held = ", ".join(f"{t} ({m})" for t, m in sorted(present.items())) or "none"
        return f"{names}: no {what}; the bag(s) hold: {held}"

    def _check_field(self, src: _Source, path: str) -> None:
        """`path` (a.b.c) must name a field of the definition of `src`."""
        from rosbags.typesys.store import Nodetype

        typ = src.msgtype
        for k, name in enumerate(path.split(".")):
            fields = dict(self.typestore.fielddefs[typ][1])
            if name not in fields:
                raise RosbagFormatError(
                    f"topic {src.topic}: the bag's definition of {typ} has no field {name!r} "
                    f"(needed: {path}; fields: {', '.join(fields) or 'none'})")
            node = fields[name]
            if k < len(path.split(".")) - 1:
                if node[0] != Nodetype.NAME:
                    raise RosbagFormatError(f"topic {src.topic}: field {name!r} of {typ} is not a message "
                                            f"(needed: {path})")
                typ = node[1]

    def message_count(self) -> int:
        """Messages of the read topics in all bags (the progress bar's total)."""
        return sum(len(r.indexes.get(c.id, ())) for r in self.readers for c in r.connections
                   if c.topic in self.sources)

    def messages(self) -> Iterator[tuple[_Source, int, Any]]:
        """(source, stamp ns, deserialised message) of the read topics, merged in receive-time order."""
        gens = []
        for r in self.readers:
            conns = [c for c in r.connections if c.topic in self.sources]
            if conns:
                gens.append(r.messages(connections=conns))
        deser = self.typestore.deserialize_ros1
        header = self.opts.stamp == "header"
        try:
            for conn, t_recv, raw in heapq.merge(*gens, key=lambda x: x[1]):
                src = self.sources[conn.topic]
                try:
                    msg = deser(raw, src.msgtype)
                except Exception as exc:
                    raise RosbagFormatError(f"{conn.owner.path}: topic {src.topic}: a message at "
                                            f"{t_recv} ns does not deserialise with its definition "
                                            f"({_first_line(exc)})") from None
                if header:
                    st = msg.header.stamp
                    yield src, st.sec * NS_PER_S + st.nanosec, msg
                else:
                    yield src, int(t_recv), msg
        except RosbagFormatError:
            raise
        except Exception as exc:  # a chunk cut short or damaged mid-file
            names = ", ".join(p.name for p in self.paths)
            raise RosbagFormatError(f"{names}: the bag data are damaged or cut short ({_first_line(exc)})"
                                    ) from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _get(msg: Any, path: str) -> Any:
    for name in path.split("."):
        msg = getattr(msg, name)
    return msg


# ---------------------------------------------------------------------------------------------- images


def decode_image(msg: Any) -> tuple[np.ndarray | None, str]:
    """A CompressedImage or Image message -> (BGR uint8 image, '') or (None, reason)."""
    if hasattr(msg, "format"):  # sensor_msgs/CompressedImage
        if "png" in msg.format.lower():
            return _decode_any(msg.data)
        return decode_jpeg_bytes(bytes(msg.data))
    enc = msg.encoding
    if enc not in _RAW_CONVERSIONS:
        return None, f"unsupported encoding {enc}"
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    ch = _CHANNELS.get(enc, 1)
    data = np.asarray(msg.data, dtype=np.uint8)
    if h < 1 or w < 1 or step < w * ch or data.size < h * step:
        return None, "truncated"
    img = data[:h * step].reshape(h, step)[:, :w * ch].reshape(h, w, ch) if ch > 1 else \
        data[:h * step].reshape(h, step)[:, :w]
    conv = _RAW_CONVERSIONS[enc]
    img = np.ascontiguousarray(img) if conv is None else cv2.cvtColor(np.ascontiguousarray(img),
                                                                      getattr(cv2, conv))
    return img, ""


def _decode_any(data: Any) -> tuple[np.ndarray | None, str]:
    img = cv2.imdecode(np.asarray(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    return (None, "undecodable") if img is None else (img, "")


def ordered_pool(items: Iterable[Any], work: Callable[[Any], Any], workers: int) -> Iterator[tuple[Any, Any]]:
    """(item, work(item)) in input order, `workers` threads, at most 4 x workers items in flight (bounded
    memory whatever the input length)."""
    if workers <= 1:
        for it in items:
            yield it, work(it)
        return
    with ThreadPoolExecutor(max_workers=workers) as ex:
        q: deque[tuple[Any, Future]] = deque()
        for it in items:
            q.append((it, ex.submit(work, it)))
            if len(q) >= 4 * workers:
                a, f = q.popleft()
                yield a, f.result()
        while q:
            a, f = q.popleft()
            yield a, f.result()


def _no_bar(n: int = 1) -> None:
    pass


# --------------------------------------------------------------------------------------- tables / CSV


@dataclass
class BagTables:
    """What one pass over the bags gives: per stream its stamps and field values (in merged order), the
    camera rows (camera.csv) and the counts."""

    paths: list[Path]
    streams: dict[str, tuple[list[int], dict[str, list[Any]]]] = field(default_factory=dict)
    camera: dict[str, list[Any]] = field(default_factory=lambda: {
        "timestamp": [], "width": [], "height": [], "frame_id": [], "filename": [], "camera": []})
    topics: dict[str, str] = field(default_factory=dict)  # stream/camera -> topic read
    undecodable: list[dict[str, Any]] = field(default_factory=list)
    messages: int = 0

    def csv(self, fname: str) -> str:
        """The file `fname` of the export, text exactly as pipeline.sim.udacity_export writes it."""
        if fname == "camera.csv":
            c = self.camera
            return csv_text(UDACITY_COLUMNS[fname], [_ints(c["timestamp"]), _ints(c["width"]),
                                                     _ints(c["height"]), np.asarray(c["frame_id"], dtype=str),
                                                     np.asarray(c["filename"], dtype=str)])
        if fname == "interpolated.csv":
            return self._interpolated()
        stream = FILE_STREAM[fname]
        t, vals = self.streams.get(stream, ([], {c: [] for c in STREAM_FIELDS[stream][1]}))
        cols = [_ints(t)] + [_ints(vals[c]) if c in INT_COLUMNS else py2_float_str(np.asarray(vals[c],
                                                                                              np.float64))
                             for c in UDACITY_COLUMNS[fname][1:]]
        return csv_text(UDACITY_COLUMNS[fname], cols)

    def _interpolated(self) -> str:
        """bagdump's interpolated.csv: every camera row with the steering and gps values time-interpolated
        at its stamp (linear inside, last value after the last sample, 0.0 before the first)."""
        c = self.camera
        t = np.asarray(c["timestamp"], dtype=np.int64)
        cols = [pandas_datetime_str(t), _ints(t), _ints(c["width"]), _ints(c["height"]),
                np.asarray(c["frame_id"], dtype=str), np.asarray(c["filename"], dtype=str)]
        for stream, names in (("steering", ("angle", "torque", "speed")), ("gps", ("lat", "long", "alt"))):
            ts, vals = self.streams.get(stream, ([], {n: [] for n in names}))
            ts = np.asarray(ts, dtype=np.int64)
            order = np.argsort(ts, kind="stable")
            for n in names:
                cols.append(py2_float_str(_interp_held(t, ts[order], np.asarray(vals[n], np.float64)[order])))
        return csv_text(UDACITY_COLUMNS["interpolated.csv"], cols)


def _ints(a: Any) -> np.ndarray:
    return np.asarray(a, dtype=np.int64).astype(str)


def _interp_held(t: np.ndarray, ts: np.ndarray, v: np.ndarray) -> np.ndarray:
    """bagdump's pandas interpolate(method='time') + fillna(0): linear inside, last value after, 0 before
    (times relative to the first camera stamp, exact in float64)."""
    if ts.size == 0 or t.size == 0:
        return np.zeros(t.size)
    t_ref = int(min(t[0], ts[0]))
    out = np.interp((t - t_ref).astype(np.float64), (ts - t_ref).astype(np.float64), v)
    out[t < ts[0]] = 0.0
    return out


def read_bags(
    bags: Sequence[Path],
    opts: BagOptions,
    *,
    streams: Iterable[str] = tuple(STREAM_FIELDS),
    cameras: Iterable[str] = tuple(CAMERA_DIRS),
    required: Iterable[str] = (),
    on_image: Callable[[int, str, int, Any], Any] | None = None,
    on_result: Callable[[int, Any], None] | None = None,
    progress: Callable[[int], None] = _no_bar,
) -> BagTables:
    """One pass over `bags`: the stream values and camera rows; every camera message goes to
    `on_image(row, camera, stamp_ns, msg)` in the thread pool (if given) and its result to
    `on_result(row, result)` in row order. Camera rows get width/height 0 unless `on_result` sets them."""
    tables = BagTables(paths=list(bags))
    with BagSet(bags, opts, streams=streams, cameras=cameras, required=required) as bs:
        tables.topics = {s.name: s.topic for s in bs.sources.values()}
        for src in bs.sources.values():
            if src.kind == "stream":
                tables.streams[src.name] = ([], {c: [] for c in STREAM_FIELDS[src.name][1]})
        cam = tables.camera

        def rows() -> Iterator[tuple[int, str, int, Any]]:
            for src, t_ns, msg in bs.messages():
                tables.messages += 1
                progress(1)
                if src.kind == "stream":
                    ts, vals = tables.streams[src.name]
                    ts.append(t_ns)
                    for col, fp in STREAM_FIELDS[src.name][1].items():
                        vals[col].append(_get(msg, fp))
                    continue
                k = len(cam["timestamp"])
                cam["timestamp"].append(t_ns)
                cam["width"].append(0)
                cam["height"].append(0)
                cam["frame_id"].append(msg.header.frame_id)
                cam["filename"].append(f"{CAMERA_DIRS[src.name]}/{t_ns}.jpg")
                cam["camera"].append(src.name)
                if on_image is not None:
                    yield k, src.name, t_ns, msg

        work = (lambda a: on_image(*a)) if on_image is not None else None
        for (k, _, _, _), res in ordered_pool(rows(), work or (lambda a: None), opts.workers):
            if on_result is not None:
                on_result(k, res)
    return tables


# ----------------------------------------------------------------------------------------------- export


def export_udacity_bags(
    inputs: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    opts: BagOptions | None = None,
    *,
    progress: Callable[[int], None] = _no_bar,
    on_total: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Bags of one drive -> a udacity-driving-reader bagdump folder `out_dir` (atomically: a failure leaves
    `out_dir` as it was): steering, throttle, brake, gear, imu, gps, camera and interpolated.csv plus
    left/, center/, right/ JPEGs. A stream whose topic is absent gets a header-only file, as bagdump.
    Requires the steering topic and one camera topic. Returns a JSON-ready summary."""
    opts = opts or BagOptions()
    bags = find_bags(inputs)
    if on_total is not None:
        with BagSet(bags, opts, streams=STREAM_FIELDS, cameras=CAMERA_DIRS,
                    required=("steering", "camera")) as bs:
            on_total(bs.message_count())

    def build(tmp: Path) -> dict[str, Any]:
        for d in CAMERA_DIRS.values():
            (tmp / d).mkdir()
        sizes: dict[int, tuple[int, int]] = {}

        def write_image(k: int, cam: str, t_ns: int, msg: Any) -> tuple[int, int, str, str]:
            name = f"{CAMERA_DIRS[cam]}/{t_ns}.jpg"
            img, why = decode_image(msg)
            if hasattr(msg, "format"):
                if img is not None or bytes(msg.data[:2]) == b"\xff\xd8":
                    (tmp / name).write_bytes(bytes(msg.data))  # as recorded: no re-encoding
            elif img is not None:
                ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, RAW_JPEG_QUALITY])
                if not ok:
                    img, why = None, "JPEG encoding failed"
                else:
                    (tmp / name).write_bytes(buf.tobytes())
            if img is None:
                return 0, 0, why, name
            return img.shape[1], img.shape[0], "", name

        bad: list[dict[str, Any]] = []

        def result(k: int, r: tuple[int, int, str, str]) -> None:
            sizes[k] = (r[0], r[1])
            if r[2]:
                bad.append({"row": k, "file": r[3], "reason": r[2]})

        tables = read_bags(bags, opts, required=("steering", "camera"), on_image=write_image,
                           on_result=result, progress=progress)
        tables.camera["width"] = [sizes[k][0] for k in range(len(tables.camera["timestamp"]))]
        tables.camera["height"] = [sizes[k][1] for k in range(len(tables.camera["timestamp"]))]
        tables.undecodable = bad
        for fname in UDACITY_COLUMNS:
            (tmp / fname).write_text(tables.csv(fname), encoding="utf-8", newline="")
        cams = tables.camera["camera"]
        return {
            "bags": [str(p) for p in bags], "out": str(out_dir), "stamp": opts.stamp,
            "messages": tables.messages, "topics": tables.topics,
            "rows": {f: len(tables.streams.get(s, ([],))[0]) for s, (f, _) in STREAM_FIELDS.items()}
            | {"camera.csv": len(cams)},
            "images": {c: cams.count(c) for c in CAMERA_DIRS if c in tables.topics},
            "undecodable": len(bad), "undecodable_images": bad[:100],
        }

    return replace_dir_atomic(out_dir, build)


# ------------------------------------------------------------------------------------- stage inputs


def bag_csv_texts(drive_dir: str | os.PathLike[str], files: Iterable[str], opts: BagOptions | None = None,
                  *, required_files: Iterable[str] = ()) -> tuple[dict[str, str], list[Path], dict[str, str]]:
    """The export CSV text of `files` for a drive folder of bags, without writing anything: what
    `n2c udacity export` would write (camera.csv with width/height 0: images are not decoded here).
    Returns (file -> text for the files whose topics the bags hold, the bags, stream/camera -> topic).
    A file of `required_files` whose topic is absent raises, listing the topics present."""
    opts = opts or BagOptions()
    bags = find_bags([drive_dir])
    files = set(files)
    streams = [FILE_STREAM[f] for f in files if f in FILE_STREAM]
    cameras = tuple(CAMERA_DIRS) if "camera.csv" in files else ()
    req = [FILE_STREAM[f] for f in required_files if f in FILE_STREAM]
    tables = read_bags(bags, opts, streams=streams, cameras=cameras, required=req)
    out = {f: tables.csv(f) for f in files
           if (f == "camera.csv" and any(c in tables.topics for c in CAMERA_DIRS))
           or FILE_STREAM.get(f) in tables.streams}
    return out, bags, tables.topics


def bag_frames(
    drive_dir: str | os.PathLike[str],
    camera: str = "center_camera",
    opts: BagOptions | None = None,
    *,
    size: tuple[int, int] | None = None,
) -> tuple[Iterator[tuple[int, np.ndarray]], dict[str, Any]]:
    """The frames of one camera (frame_id `camera`) of a drive folder of bags, decoded in threads and
    resized to `size` = (W, H) with cv2.INTER_AREA (as write_frame_shards), as (frame number, BGR image)
    in order; frame number = the camera.csv row. `state` (the second value) is filled as the iterator
    runs: t_ns and frame of every row of `camera`, the undecodable ones with their reason, the bags."""
    opts = opts or BagOptions()
    bags = find_bags([drive_dir])
    state: dict[str, Any] = {"bags": bags, "frames": [], "t_ns": [], "lost": [], "reasons": [],
                             "width": None, "height": None}

    def work(k: int, cam: str, t_ns: int, msg: Any) -> tuple[np.ndarray | None, str] | None:
        if msg.header.frame_id != camera:
            return None
        img, why = decode_image(msg)
        if img is not None:
            if state["width"] is None:
                state["width"], state["height"] = img.shape[1], img.shape[0]
            if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
                img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA)
        return img, why

    def frames() -> Iterator[tuple[int, np.ndarray]]:
        with BagSet(bags, opts, cameras=CAMERA_DIRS, required=("camera",)) as bs:
            def rows() -> Iterator[tuple[int, str, int, Any]]:
                for k, (src, t_ns, msg) in enumerate(bs.messages()):
                    yield k, src.name, t_ns, msg

            for (k, _, t_ns, _), res in ordered_pool(rows(), lambda a: work(*a), opts.workers):
                if res is None:
                    continue
                state["frames"].append(k)
                state["t_ns"].append(t_ns)
                img, why = res
                state["lost"].append(img is None)
                if img is None:
                    state["reasons"].append({"frame": k, "file": f"{CAMERA_DIRS.get(camera, camera)}/"
                                                                 f"{t_ns}.jpg", "reason": why})
                    continue
                yield k, img

    return frames(), state


def fps_of(t_ns: Sequence[int]) -> float | None:
    """Mean frame rate (Hz) over the span of the stamps; None for fewer than two frames."""
    if len(t_ns) < 2 or t_ns[-1] == t_ns[0]:
        return None
    return (len(t_ns) - 1) / ((t_ns[-1] - t_ns[0]) / NS_PER_S)


class _LateFrameTimes:
    """The (frame, t_ns) table of frames read from bags, known only once every frame has been read:
    write_frame_shards uses `frame_times.select(...)` after its last frame, so this builds the table then
    (one pass over the bags, not two)."""

    def __init__(self, state: dict[str, Any]) -> None:
        self.state = state

    def select(self, *exprs: Any) -> Any:
        import polars as pl

        return pl.DataFrame({"frame": np.asarray(self.state["frames"], dtype=np.int64),
                             "t_ns": np.asarray(self.state["t_ns"], dtype=np.int64)}).select(*exprs)


def bag_udacity_frames(
    drive_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    size: tuple[int, int] | None = None,
    shard_frames: int = 2048,
    camera: str = "center_camera",
    options: BagOptions | None = None,
) -> tuple[Any, dict[str, Any]]:
    """udacity.export.udacity_frames for a drive folder of bags: the `camera` images -> frame shards +
    a video report with the same keys (frame number = camera.csv row of the export); an image that fails
    to decode is a dropped frame, counted and listed with its reason."""
    from pipeline.udacity.export import MAX_DROPPED_SHOWN, _index_ranges
    from pipeline.video.frame_store import write_frame_shards

    it, st = bag_frames(drive_dir, camera, options, size=size)
    report: dict[str, Any] = {"path": ", ".join(str(p) for p in st["bags"]), "opened": True, "camera": camera}

    def finish() -> dict[str, Any]:
        n = len(st["frames"])
        if n == 0:
            raise RosbagFormatError(f"{drive_dir}: no image with header frame_id {camera!r} on the camera "
                                    "topics")
        lost = np.asarray(st["lost"], dtype=bool)
        frames, t_ns = np.asarray(st["frames"], dtype=np.int64), np.asarray(st["t_ns"], dtype=np.int64)
        dropped = int(lost.sum())
        notes = []
        if dropped:
            kinds = sorted({r["reason"].split(":")[0] for r in st["reasons"]})
            notes.append(f"{dropped} of {n} {camera} image(s) dropped ({', '.join(kinds)})")
        report.update({
            "frames_decoded": n - dropped, "frames_expected": n, "container_frames": None,
            "fps": fps_of(st["t_ns"]), "width": st["width"], "height": st["height"], "dropped": dropped,
            "dropped_ranges": _index_ranges(frames, lost),
            "dropped_frames": st["reasons"][:MAX_DROPPED_SHOWN],
            "out_of_order": int(np.count_nonzero(np.diff(t_ns) <= 0)) if n > 1 else 0,
            "beyond_expected": 0, "size_mismatch": 0, "camera_csv_bad_rows": 0, "notes": notes,
        })
        return {"video": report, "source_drive": str(drive_dir), "camera": camera}

    index = write_frame_shards(it, out_dir, size=size, shard_frames=shard_frames,
                               frame_times=_LateFrameTimes(st), extra_meta=finish)  # type: ignore[arg-type]
    return index, report


# ------------------------------------------------------------------------------------ the stages' entry


def drive_timeline(path: str | os.PathLike[str], vehicle: Any, *, options: BagOptions | None = None,
                   **kw: Any) -> tuple[Any, Any]:
    """pipeline.udacity.bagdump.udacity_timeline of a drive folder holding an export or ROS bags (*.bag, no
    steering.csv): the bags give the export's files in memory (`bag_csv_texts`), so the timeline equals
    the one of their export. A topic missing for a required channel raises, listing the topics held."""
    from pipeline.udacity.bagdump import udacity_timeline

    if not is_bag_drive(path):
        return udacity_timeline(path, vehicle, **kw)
    files: set[str] = {f"{ch.message}.csv" for ch in vehicle.channels.values()}
    required = {f"{ch.message}.csv" for ch in vehicle.channels.values() if ch.required}
    texts = bag_csv_texts(path, files | {"camera.csv", "gps.csv"}, options, required_files=required)[0]
    return udacity_timeline(path, vehicle, texts=texts, **kw)


def drive_frames(drive_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
                 options: BagOptions | None = None, **kw: Any) -> tuple[Any, dict[str, Any]]:
    """pipeline.udacity.export.udacity_frames of a drive folder holding an export or ROS bags
    (`bag_udacity_frames`: same frame numbers, same report keys)."""
    from pipeline.udacity.export import udacity_frames

    if not is_bag_drive(drive_dir):
        return udacity_frames(drive_dir, out_dir, **kw)
    kw.pop("workers", None)
    kw.pop("bad_rows", None)
    return bag_udacity_frames(drive_dir, out_dir, options=options, **kw)
