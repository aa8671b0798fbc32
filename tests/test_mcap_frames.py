"""MCAP CAN reading against files from the libraries' own writers, and n2c's writer against their readers.

ROS 2 files come from `mcap_ros2.writer.Writer` (mcap-ros2-support's CDR encoder), JSON files from
mcap's plain `Writer`; what n2c writes is checked with mcap's reader + mcap-ros2-support's
DecoderFactory and `json.loads`, and the CDR bytes against the library's own encoder.
"""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from pipeline.frames.mcap_frames import ROS2_FRAME, ROS2_FRAME_MSGDEF, read_mcap_frames, write_mcap_frames
from pipeline.frames.schema import FRAMES_SCHEMA, FrameReadError

T0 = 1_700_000_000_000_000_000


def random_rows(seed: int, n: int, buses=("can0", "can1")) -> list[dict]:
    rng = np.random.default_rng(seed)
    t = T0 + np.cumsum(rng.integers(1_000, 2_000_000, n))
    rows = []
    for i in range(n):
        ext = bool(rng.integers(0, 2))
        rows.append(
            {
                "t_ns": int(t[i]),
                "bus": buses[int(rng.integers(0, len(buses)))],
                "id": int(rng.integers(0, 0x1FFFFFFF if ext else 0x7FF)),
                "extended": ext,
                "data": bytes(rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8)),
            }
        )
    return rows


def ros2_message(row: dict, *, frame_id: str, stamp: bool = True, rtr=False, err=False) -> dict:
    sec, nsec = divmod(row["t_ns"], 1_000_000_000) if stamp else (0, 0)
    data = list(row["data"]) + [0] * (8 - len(row["data"]))
    return {
        "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id},
        "id": row["id"],
        "is_rtr": rtr,
        "is_extended": row["extended"],
        "is_error": err,
        "dlc": len(row["data"]),
        "data": data,
    }


def as_table(rows: list[dict]) -> pl.DataFrame:
    return pl.DataFrame(
        {
            "t_ns": [r["t_ns"] for r in rows],
            "bus": [r["bus"] for r in rows],
            "id": [r["id"] for r in rows],
            "extended": [r["extended"] for r in rows],
            "fd": [r.get("fd", False) for r in rows],
            "dlc": [len(r["data"]) for r in rows],
            "data": [r["data"] for r in rows],
        },
        schema=FRAMES_SCHEMA,
    )


def test_ros2_can_msgs_frame_from_mcap_ros2_writer(tmp_path):
    rows = random_rows(1, 400)
    path = tmp_path / "drive.mcap"
    with path.open("wb") as fh, Ros2Writer(fh) as writer:
        schema = writer.register_msgdef(ROS2_FRAME, ROS2_FRAME_MSGDEF)
        for i, row in enumerate(rows):
            stamped = i % 5 != 0  # every fifth message has a zero stamp: its time is the log time
            writer.write_message(
                f"/{row['bus']}/rx",
                schema,
                ros2_message(row, frame_id=row["bus"], stamp=stamped),
                log_time=row["t_ns"],
            )
        writer.write_message(
            "/can0/rx", schema, ros2_message(rows[0], frame_id="can0", rtr=True), log_time=T0
        )
        writer.write_message(
            "/can0/rx", schema, ros2_message(rows[0], frame_id="can0", err=True), log_time=T0
        )
    frames, report = read_mcap_frames(path)
    assert frames.equals(as_table(rows))
    assert (report.remote, report.error_frames, report.bad) == (1, 1, 0)
    assert report.records == len(rows) + 2


def test_shared_frame_id_falls_back_to_topic_names(tmp_path):
    """ros2_socketcan's default frame_id 'can' on two interfaces must not merge the two buses."""
    rows = random_rows(2, 60)
    path = tmp_path / "shared.mcap"
    with path.open("wb") as fh, Ros2Writer(fh) as writer:
        schema = writer.register_msgdef(ROS2_FRAME, ROS2_FRAME_MSGDEF)
        for row in rows:
            writer.write_message(
                f"/{row['bus']}/from_can_bus", schema, ros2_message(row, frame_id="can"), log_time=row["t_ns"]
            )
    frames, report = read_mcap_frames(path)
    assert frames["bus"].to_list() == [f"/{r['bus']}/from_can_bus" for r in rows]
    assert any("frame_id 'can'" in n for n in report.notes)


def json_mcap(path, channels: dict[str, list[dict]], extra_topic: tuple[str, bytes] | None = None):
    with path.open("wb") as fh:
        writer = McapWriter(fh)
        writer.start()
        sid = writer.register_schema("CanFrame", "jsonschema", b"{}")
        for topic, messages in channels.items():
            cid = writer.register_channel(topic, "json", sid)
            for k, msg in enumerate(messages):
                writer.add_message(cid, log_time=T0 + k, publish_time=T0 + k, data=json.dumps(msg).encode())
        if extra_topic:
            cid = writer.register_channel(extra_topic[0], "raw", 0)
            writer.add_message(cid, log_time=T0, publish_time=T0, data=extra_topic[1])
        writer.finish()


def test_json_channel_variants(tmp_path):
    path = tmp_path / "json.mcap"
    messages = [
        {"timestamp": T0 + 10, "id": 0x123, "data": [1, 2, 3]},
        {"timestamp": 1_700_000_000.5, "id": 0x18DAF110, "data": "0a0b", "extended": True, "bus": "body"},
        {"id": 0x7FF, "data": list(range(12)), "fd": True},  # no timestamp: log time
        {"timestamp": T0 + 40, "id": 0x100, "data": [256]},  # bad: byte out of range
        {"timestamp": T0 + 50, "id": 0x101, "data": [], "remote": True},
        {"timestamp": T0 + 60, "id": 0x1FFFFFFF, "data": [9]},  # extended inferred
    ]
    imu = [{"ax": 0.1, "ay": 0.2}, {"ax": 0.3}]  # a JSON channel that is not CAN: skipped, not bad
    json_mcap(path, {"/can/raw": messages, "/imu": imu}, extra_topic=("/camera", b"\xff\xd8jpeg"))
    frames, report = read_mcap_frames(path)
    assert frames["t_ns"].to_list() == [T0 + 2, T0 + 10, T0 + 60, 1_700_000_000_500_000_000]
    assert frames["id"].to_list() == [0x7FF, 0x123, 0x1FFFFFFF, 0x18DAF110]
    assert frames["bus"].to_list() == ["/can/raw", "/can/raw", "/can/raw", "body"]
    assert frames["extended"].to_list() == [False, False, True, True]
    assert frames["fd"].to_list() == [True, False, False, False]
    assert frames["data"].to_list() == [bytes(range(12)), b"\x01\x02\x03", b"\x09", b"\x0a\x0b"]
    assert report.bad_lines == [4] and report.remote == 1
    assert any("/imu" in n for n in report.notes)


def test_topic_selection(tmp_path):
    path = tmp_path / "two.mcap"
    json_mcap(path, {"/a": [{"id": 1, "data": [1]}], "/b": [{"id": 2, "data": [2]}]})
    frames, _ = read_mcap_frames(path, topics=["/b"])
    assert frames["id"].to_list() == [2]
    with pytest.raises(FrameReadError, match="no topic /nope"):
        read_mcap_frames(path, topics=["/nope"])


def test_writer_ros2_checked_by_library_decoder(tmp_path):
    rows = random_rows(3, 300, buses=("can0", "1", "oscc"))
    table = as_table(rows)
    path = write_mcap_frames(table, tmp_path / "out.mcap")
    encoder = serialize_dynamic(ROS2_FRAME, ROS2_FRAME_MSGDEF)[ROS2_FRAME]
    seen = []
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert {c.topic for c in reader.get_summary().channels.values()} == {
            "/can/can0",
            "/can/bus1",
            "/can/oscc",
        }
        for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            assert schema.name == ROS2_FRAME and channel.message_encoding == "cdr"
            seen.append(
                {
                    "t_ns": msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                    "bus": msg.header.frame_id,
                    "id": msg.id,
                    "extended": msg.is_extended,
                    "data": bytes(msg.data)[: msg.dlc],
                }
            )
            assert message.log_time == seen[-1]["t_ns"]
            assert not (msg.is_rtr or msg.is_error)
            assert message.data == bytes(
                encoder(
                    {
                        "header": {
                            "stamp": {"sec": msg.header.stamp.sec, "nanosec": msg.header.stamp.nanosec},
                            "frame_id": msg.header.frame_id,
                        },
                        "id": msg.id,
                        "is_rtr": False,
                        "is_extended": msg.is_extended,
                        "is_error": False,
                        "dlc": msg.dlc,
                        "data": list(msg.data),
                    }
                )
            )
    assert seen == [{k: r[k] for k in ("t_ns", "bus", "id", "extended", "data")} for r in rows]
    back, report = read_mcap_frames(path)
    assert back.equals(table) and report.bad == 0


def test_writer_json_checked_with_json_loads(tmp_path):
    rows = random_rows(4, 100)
    rows[5]["data"], rows[5]["fd"] = bytes(range(64)), True
    table = as_table(rows)
    path = write_mcap_frames(table, tmp_path / "out.mcap", encoding="json", topic_prefix="/vehicle/can")
    got = []
    with path.open("rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            assert channel.message_encoding == "json" and channel.topic.startswith("/vehicle/can/")
            got.append(json.loads(message.data))
    assert [g["timestamp"] for g in got] == [r["t_ns"] for r in rows]
    assert [bytes(g["data"]) for g in got] == [r["data"] for r in rows]
    assert [g["fd"] for g in got] == [r.get("fd", False) for r in rows]
    back, _ = read_mcap_frames(path)
    assert back.equals(table)


def test_writer_is_deterministic_atomic_and_refuses_fd_as_ros2(tmp_path):
    table = as_table(random_rows(5, 50))
    a = write_mcap_frames(table, tmp_path / "a.mcap")
    b = write_mcap_frames(table.reverse(), tmp_path / "b.mcap")  # input order does not matter
    assert a.read_bytes() == b.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "b.mcap"]  # no temp files left
    fd = table.with_columns(pl.lit(True).alias("fd"))
    with pytest.raises(ValueError, match="json"):
        write_mcap_frames(fd, tmp_path / "fd.mcap")
    assert not (tmp_path / "fd.mcap").exists()


def test_truncated_and_corrupt_mcap(tmp_path):
    table = as_table(random_rows(6, 3000))
    path = write_mcap_frames(table, tmp_path / "whole.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-200])  # footer and summary gone: read linearly
    frames, report = read_mcap_frames(cut)
    assert frames.equals(table)
    assert any("linearly" in n for n in report.notes)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap at all")
    with pytest.raises(FrameReadError, match="junk.mcap"):
        read_mcap_frames(junk)


def test_truncated_inside_the_data_keeps_whole_chunks(tmp_path):
    rows = random_rows(7, 3000)
    path = tmp_path / "chunks.mcap"
    with path.open("wb") as fh, Ros2Writer(fh, chunk_size=4096) as writer:
        schema = writer.register_msgdef(ROS2_FRAME, ROS2_FRAME_MSGDEF)
        for row in rows:
            writer.write_message("/can0/rx", schema, ros2_message(row, frame_id="can0"), log_time=row["t_ns"])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 6 // 10])
    frames, report = read_mcap_frames(cut)
    rows = [{**r, "bus": "can0"} for r in rows]
    assert 0 < frames.height < len(rows)
    assert frames.equals(as_table(rows[: frames.height]))
    assert report.bad == 1 and any("truncated" in n for n in report.notes)
