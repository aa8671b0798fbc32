"""CAN frames in MCAP: read ROS 2 `can_msgs/msg/Frame` and JSON CAN channels, and write frames tables.

Reading understands two kinds of channel:

- ROS 2 (CDR, `ros2msg` schema) `can_msgs/msg/Frame` (and `ros2_socketcan_msgs/msg/FdFrame`, whose
  frames count as FD when they carry more than 8 bytes), decoded by mcap-ros2-support's
  DecoderFactory. `t_ns` is `header.stamp` when non-zero, else the MCAP log time. `bus` is
  `header.frame_id` when it is set and names one topic only; otherwise (empty, or a frame_id such as
  ros2_socketcan's default "can" shared by several topics) the topic name, so buses never merge.
- JSON (`message_encoding` "json") messages `{"timestamp": ns int | s float, "id": int, "data": [ints]
  | "hex", "extended": bool?, "bus": str?, "fd": bool?}`; `bus` defaults to the topic, `extended` to
  id > 0x7FF, `fd` to more than 8 bytes, a missing timestamp to the log time. In auto mode a JSON
  channel whose first message has no `id`/`data` is not CAN and is skipped (and named in the report).

`write_mcap_frames` writes a frames table back as MCAP, one topic per bus, in time order, atomically.
"""

from __future__ import annotations

import io
import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Schema
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory

from pipeline import __version__
from pipeline.core.atomic import write_atomic
from pipeline.frames.common import columns_table, fail_if_nothing_parsed, finish_frames, load_source
from pipeline.frames.schema import FrameReadError, ParseReport, conform

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS2_FRAME = "can_msgs/msg/Frame"
ROS2_FD_FRAME = "ros2_socketcan_msgs/msg/FdFrame"
_ROS2_CAN_SCHEMAS = {ROS2_FRAME, "can_msgs/Frame", ROS2_FD_FRAME}

ROS2_FRAME_MSGDEF = """std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data

================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id

================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""

JSON_FRAME_SCHEMA = {
    "title": "n2c CAN frame",
    "type": "object",
    "properties": {
        "timestamp": {"type": "integer", "description": "UTC epoch nanoseconds"},
        "bus": {"type": "string"},
        "id": {"type": "integer", "description": "arbitration id without flag bits"},
        "extended": {"type": "boolean"},
        "fd": {"type": "boolean"},
        "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}},
    },
    "required": ["timestamp", "bus", "id", "extended", "fd", "data"],
}


# --------------------------------------------------------------------------------------------------
# reading


class _Rows:
    """Per-record columns collected while walking an MCAP file (built into one table at the end)."""

    def __init__(self) -> None:
        self.cols: dict[str, list] = {k: [] for k in ("t_ns", "id", "extended", "fd", "dlc", "data")}
        self.topic: list[str] = []
        self.frame_id: list[str] = []
        self.explicit: list[bool] = []
        self.pos: list[int] = []
        self.raw: list[str] = []

    def add(
        self,
        *,
        t_ns: int,
        id: int,
        extended: bool,
        fd: bool,
        dlc: int,
        data: bytes,
        topic: str,
        frame_id: str,
        explicit: bool,
        pos: int,
        raw: str,
    ) -> None:
        for key, value in (
            ("t_ns", t_ns),
            ("id", id),
            ("extended", extended),
            ("fd", fd),
            ("dlc", dlc),
            ("data", data),
        ):
            self.cols[key].append(value)
        self.topic.append(topic)
        self.frame_id.append(frame_id)
        self.explicit.append(explicit)
        self.pos.append(pos)
        self.raw.append(raw)


def _channel_kind(channel: Channel, schema: Schema | None, forced: bool) -> str | None:
    """'ros2', 'json' or 'json?' (auto-detected, unconfirmed) for channels read as CAN frames, else None."""
    if channel.message_encoding == "cdr" and schema is not None and schema.encoding == "ros2msg":
        return "ros2" if (schema.name in _ROS2_CAN_SCHEMAS or forced) else None
    if channel.message_encoding == "json":
        return "json" if forced else "json?"  # unconfirmed until its first message decodes as a frame
    return None


def _ros2_record(obj: Any, schema_name: str, log_time: int) -> tuple[str, dict[str, Any]]:
    """('frame'|'remote'|'error', fields) from a decoded ROS 2 CAN message."""
    if getattr(obj, "is_error", False):
        return "error", {}
    if getattr(obj, "is_rtr", False):
        return "remote", {}
    stamp = obj.header.stamp
    t_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    data = bytes(obj.data)
    length = getattr(obj, "dlc", None)
    if length is None:
        length = getattr(obj, "len", len(data))
    is_fd = schema_name == ROS2_FD_FRAME and int(length) > 8
    claimed = int(length) if is_fd or schema_name == ROS2_FD_FRAME else min(int(length), 8)
    ident = int(obj.id)
    return "frame", {
        "t_ns": t_ns if t_ns != 0 else int(log_time),
        "id": ident,
        "extended": bool(getattr(obj, "is_extended", ident > 0x7FF)),
        "fd": is_fd,
        "dlc": claimed,
        "data": data[:claimed],
        "frame_id": str(obj.header.frame_id or ""),
        "explicit": False,
    }


def _json_record(raw: bytes, log_time: int) -> tuple[str, dict[str, Any]]:
    """('frame'|'remote'|'error', fields) from one JSON CAN message; raises ValueError when malformed."""
    msg = json.loads(raw)
    if not isinstance(msg, dict) or "id" not in msg or "data" not in msg:
        raise ValueError("not a JSON object with 'id' and 'data'")
    if msg.get("error"):
        return "error", {}
    if msg.get("remote") or msg.get("rtr"):
        return "remote", {}
    ts = msg.get("timestamp")
    if ts is None:
        t_ns = int(log_time)
    elif isinstance(ts, bool) or not isinstance(ts, int | float):
        raise ValueError(f"timestamp {ts!r} is neither integer ns nor float seconds")
    else:
        t_ns = ts if isinstance(ts, int) else round(ts * 1e9)
    ident = msg["id"]
    if isinstance(ident, bool) or not isinstance(ident, int) or ident < 0:
        raise ValueError(f"id {ident!r} is not a non-negative integer")
    payload = msg["data"]
    data = bytes.fromhex(payload) if isinstance(payload, str) else bytes(payload)  # ValueError if > 255
    bus = msg.get("bus")
    return "frame", {
        "t_ns": t_ns,
        "id": ident,
        "extended": bool(msg.get("extended", ident > 0x7FF)),
        "fd": bool(msg.get("fd", len(data) > 8)),
        "dlc": len(data),
        "data": data,
        "frame_id": "" if bus is None else str(bus),
        "explicit": bus is not None,
    }


def _resolve_bus(table: pl.DataFrame, report: ParseReport) -> pl.DataFrame:
    """bus = explicit JSON bus, else a frame_id that names one topic only, else the topic name."""
    named = table.filter(~pl.col("_explicit") & (pl.col("_frame_id") != ""))
    per_id = named.group_by("_frame_id").agg(pl.col("_topic").unique().sort()).sort("_frame_id")
    shared = per_id.filter(pl.col("_topic").list.len() > 1)
    for frame_id, topics in shared.iter_rows():
        report.notes.append(
            f"frame_id {frame_id!r} appears on topics {', '.join(topics)}: their bus is the topic name"
        )
    unique_ids = per_id.filter(pl.col("_topic").list.len() == 1)["_frame_id"]
    if unique_ids.len():
        report.notes.append("ROS 2 bus names from header.frame_id: " + ", ".join(unique_ids.to_list()))
    bus = (
        pl.when(pl.col("_explicit") | pl.col("_frame_id").is_in(unique_ids.implode()))
        .then(pl.col("_frame_id"))
        .otherwise(pl.col("_topic"))
    )
    return table.with_columns(bus.alias("bus")).drop("_topic", "_frame_id", "_explicit")


def read_mcap_frames(
    source: str | Path | bytes, *, topics: list[str] | None = None, name: str | None = None
) -> tuple[pl.DataFrame, ParseReport]:
    """Read CAN frames from an MCAP (ROS 2 can_msgs/msg/Frame or JSON channels), optionally only `topics`."""
    raw_bytes, report = load_source(source, name)
    label = report.source
    if not raw_bytes.startswith(MCAP_MAGIC):
        raise FrameReadError(f"{label}: not an MCAP file (no MCAP magic at the start)")
    stream = io.BytesIO(raw_bytes)
    try:
        summary = make_reader(stream).get_summary()
    except Exception as exc:  # noqa: BLE001 - a truncated file has no footer; read it linearly instead
        summary = None
        report.notes.append(
            f"MCAP summary unreadable ({type(exc).__name__}: {exc}); reading the file linearly"
        )
    forced = set(topics) if topics else None
    if summary is not None and forced:
        known = {ch.topic for ch in summary.channels.values()}
        unknown = sorted(forced - known)
        if unknown:
            raise FrameReadError(
                f"{label}: no topic {', '.join(unknown)} in this MCAP; "
                f"it has {', '.join(sorted(known)) or 'none'}"
            )
    kinds: dict[int, str | None] = {}
    skipped: set[str] = set()
    decoders: dict[int, Callable[[bytes], Any]] = {}
    factory = DecoderFactory()
    rows = _Rows()
    n = 0

    def kind_of(schema: Schema | None, channel: Channel) -> str | None:
        if channel.id not in kinds:
            wanted = forced is None or channel.topic in forced
            kind = _channel_kind(channel, schema, forced is not None) if wanted else None
            if wanted and kind is None:
                skipped.add(channel.topic)
            if kind == "ros2":
                decoder = factory.decoder_for(channel.message_encoding, schema)
                if decoder is None:
                    kind = None
                else:
                    decoders[channel.id] = decoder
            kinds[channel.id] = kind
        return kinds[channel.id]

    stream.seek(0)
    if summary is not None:
        wanted_topics = sorted(
            {
                ch.topic
                for cid, ch in summary.channels.items()
                if kind_of(summary.schemas.get(ch.schema_id), ch) is not None
            }
        )
        messages = (
            make_reader(stream).iter_messages(topics=wanted_topics, log_time_order=False)
            if wanted_topics
            else iter(())
        )
    else:
        messages = NonSeekingReader(stream).iter_messages(log_time_order=False)
    it = iter(messages)
    while True:
        try:
            schema, channel, message = next(it)
        except StopIteration:
            break
        except Exception as exc:  # noqa: BLE001 - truncated chunk, bad record, CRC mismatch
            report.add_bad(
                [n + 1], [f"message {n + 1}: unreadable, reading stopped here ({type(exc).__name__}: {exc})"]
            )
            report.records += 1
            report.notes.append(f"MCAP truncated or corrupt after {n} messages: the rest could not be read")
            break
        kind = kind_of(schema, channel)
        if kind is None:
            continue
        n += 1
        report.records += 1
        where = f"topic {channel.topic} log_time {message.log_time}"
        try:
            if kind == "ros2":
                assert schema is not None
                what, fields = _ros2_record(decoders[channel.id](message.data), schema.name, message.log_time)
            else:
                what, fields = _json_record(message.data, message.log_time)
        except Exception as exc:  # noqa: BLE001 - any decode failure makes this one record bad
            if kind == "json?":  # first message of an auto-detected JSON channel: it is not CAN frames
                kinds[channel.id] = None
                skipped.add(channel.topic)
                report.records -= 1
                n -= 1
                continue
            report.add_bad([n], [f"message {n} ({where}): {type(exc).__name__}: {exc}"])
            continue
        if kind == "json?":
            kinds[channel.id] = "json"  # confirmed CAN: later malformed messages are bad records
        if what == "error":
            report.error_frames += 1
            continue
        if what == "remote":
            report.remote += 1
            continue
        rows.add(topic=channel.topic, pos=n, raw=where, **fields)
    if skipped:
        report.notes.append(f"topics without CAN frames, not read: {', '.join(sorted(skipped))}")
    if forced and summary is None:
        missing = sorted(forced - set(rows.topic))
        if missing:
            report.notes.append(f"requested topics with no CAN frames: {', '.join(missing)}")
    table = columns_table({**rows.cols, "bus": rows.topic}, rows.pos, rows.raw).with_columns(
        pl.Series("_topic", rows.topic, dtype=pl.String),
        pl.Series("_frame_id", rows.frame_id, dtype=pl.String),
        pl.Series("_explicit", rows.explicit, dtype=pl.Boolean),
    )
    table = _resolve_bus(table, report)
    frames = finish_frames(table, report, what="message")
    report.frames = frames.height
    fail_if_nothing_parsed(report, label, "MCAP CAN")
    if report.records == 0:
        report.notes.append("no CAN channel found in this MCAP (ROS 2 can_msgs/msg/Frame or JSON CAN)")
    return frames, report


# --------------------------------------------------------------------------------------------------
# writing


def _topic_for(bus: str, prefix: str) -> str:
    token = re.sub(r"[^A-Za-z0-9_]", "_", bus) or "bus"
    if token[0].isdigit():
        token = "bus" + token  # ROS 2 name tokens must not start with a digit
    return f"{prefix.rstrip('/')}/{token}"


def _cdr_frames(part: pl.DataFrame, frame_id: str) -> list[bytes]:
    """CDR (little-endian) can_msgs/msg/Frame payloads for rows of one bus, built as one numpy buffer."""
    fid = frame_id.encode() + b"\0"
    after_string = 12 + len(fid)  # offsets count from the end of the 4-byte encapsulation header
    p = (after_string + 3) // 4 * 4  # uint32 id is 4-aligned
    size = 4 + p + 16
    dtype = np.dtype(
        {
            "names": [
                "encap",
                "sec",
                "nanosec",
                "strlen",
                "frame_id",
                "id",
                "is_rtr",
                "is_extended",
                "is_error",
                "dlc",
                "data",
            ],
            "formats": ["V4", "<i4", "<u4", "<u4", f"S{len(fid)}", "<u4", "u1", "u1", "u1", "u1", ("u1", 8)],
            "offsets": [0, 4, 8, 12, 16, 4 + p, 4 + p + 4, 4 + p + 5, 4 + p + 6, 4 + p + 7, 4 + p + 8],
            "itemsize": size,
        }
    )
    n = part.height
    rec = np.zeros(n, dtype=dtype)
    t = part["t_ns"].to_numpy()
    rec["encap"] = np.void(b"\x00\x01\x00\x00")  # CDR_LE
    rec["sec"] = t // 1_000_000_000
    rec["nanosec"] = t % 1_000_000_000
    rec["strlen"] = len(fid)
    rec["frame_id"] = fid
    rec["id"] = part["id"].to_numpy()
    rec["is_extended"] = part["extended"].to_numpy()
    rec["dlc"] = part["dlc"].to_numpy()
    padded = part["data"].bin.encode("hex").str.pad_end(16, "0").str.decode("hex")
    rec["data"] = np.frombuffer(b"".join(padded.to_list()), dtype=np.uint8).reshape(n, 8)
    buf = rec.tobytes()
    return [buf[i * size : (i + 1) * size] for i in range(n)]


def _json_frames(part: pl.DataFrame, bus: str) -> list[bytes]:
    return [
        json.dumps(
            {"timestamp": t, "bus": bus, "id": i, "extended": e, "fd": f, "data": list(d)},
            separators=(",", ":"),
        ).encode()
        for t, i, e, f, d in part.select("t_ns", "id", "extended", "fd", "data").iter_rows()
    ]


def write_mcap_frames(
    frames: pl.DataFrame, path: str | Path, *, encoding: str = "ros2", topic_prefix: str = "/can"
) -> Path:
    """Write a frames table as MCAP (ROS 2 can_msgs/msg/Frame or JSON), one topic per bus, atomically.

    Messages go out in t_ns order (ties keep table order) with log_time = publish_time = t_ns and a
    per-topic sequence number. ROS 2 `header.frame_id` is the bus name, so reading the file back gives
    the same buses. `can_msgs/msg/Frame` holds 8 bytes at most: CAN FD tables need encoding="json".
    Returns the path written. Same table in, byte-identical file out.
    """
    if encoding not in ("ros2", "json"):
        raise ValueError(f"encoding must be 'ros2' or 'json', not {encoding!r}")
    table = conform(frames).with_row_index("_row").sort("t_ns", "_row")
    if table.height and int(table["t_ns"].min()) < 0:  # type: ignore[arg-type]
        raise ValueError("MCAP log times are unsigned: frames with negative t_ns cannot be written")
    if encoding == "ros2":
        if table["fd"].any() or (table.height and int(table["dlc"].max()) > 8):  # type: ignore[arg-type]
            raise ValueError(
                "can_msgs/msg/Frame holds classic CAN only (<= 8 bytes): use encoding='json' for CAN FD"
            )
        if table.height and int(table["t_ns"].max()) >= 2**31 * 1_000_000_000:  # type: ignore[arg-type]
            raise ValueError("header.stamp.sec is int32: t_ns beyond 2038 cannot be written as ROS 2")
    buses = sorted(table["bus"].unique().to_list())
    topics = {bus: _topic_for(bus, topic_prefix) for bus in buses}
    if len(set(topics.values())) != len(topics):
        raise ValueError(f"bus names map to clashing topics: {topics}")
    payload: list[bytes] = [b""] * table.height
    order = {bus: i for i, bus in enumerate(buses)}
    table = table.with_columns(
        pl.col("bus").replace_strict(order, return_dtype=pl.Int32).alias("_bus"),
        pl.int_range(pl.len()).alias("_i"),
        pl.int_range(pl.len()).over("bus").alias("_seq"),
    )
    for bus in buses:
        part = table.filter(pl.col("bus") == bus)
        encoded = _cdr_frames(part, bus) if encoding == "ros2" else _json_frames(part, bus)
        for i, data in zip(part["_i"].to_list(), encoded, strict=True):
            payload[i] = data
    path = Path(path)

    def write(tmp: Path) -> None:
        with tmp.open("wb") as fh:
            writer = Writer(fh, compression=CompressionType.ZSTD)
            writer.start(profile="ros2" if encoding == "ros2" else "", library=f"n2c/{__version__}")
            if encoding == "ros2":
                schema_id = writer.register_schema(ROS2_FRAME, "ros2msg", ROS2_FRAME_MSGDEF.encode())
                message_encoding = "cdr"
            else:
                schema_id = writer.register_schema(
                    "n2c/CanFrame", "jsonschema", json.dumps(JSON_FRAME_SCHEMA, sort_keys=True).encode()
                )
                message_encoding = "json"
            channel_ids = [writer.register_channel(topics[bus], message_encoding, schema_id) for bus in buses]
            for t, b, seq, data in zip(
                table["t_ns"].to_list(),
                table["_bus"].to_list(),
                table["_seq"].to_list(),
                payload,
                strict=True,
            ):
                writer.add_message(channel_ids[b], log_time=t, data=data, publish_time=t, sequence=seq)
            writer.finish()

    write_atomic(path, write)
    return path
