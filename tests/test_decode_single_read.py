"""The decode stage reads a drive's CAN log once: the CAN quality section comes from the decode's own read.

`decode_drive_with_quality(...)` (what stages/decode.py runs) must give the same can_quality.json, byte for
byte, as the earlier two-pass way (decode, then can_quality_drive reading and decoding the log again), for
a simulated drive with drops and corrupt lines, over small chunks, and for a log with an id seen both as
standard and extended frames and frames that arrive out of time order across chunks (the streams they
break are recomputed from a second read; a clean log is read once).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

import pipeline.frames.candump as candump
import pipeline.frames.read as frames_read
from pipeline.ingest.drive import decode_drive
from pipeline.quality.can_drive import CAN_QUALITY, can_quality_drive, decode_drive_with_quality
from pipeline.quality.can_stream import ChunkedStreams
from pipeline.sim.recorder import DriveSpec, RecordingParams, simulate_and_record
from pipeline.vehicle.signal_map import load_vehicle

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = load_vehicle(ROOT / "dbc/kia_soul_ev/vehicle.yaml")


@pytest.fixture(scope="module")
def sim_drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short simulated drive whose log has dropped frames (counter jumps) and corrupt lines."""
    out = tmp_path_factory.mktemp("single-read") / "d"
    spec = DriveSpec(scenario="test", seed=11, duration_s=20.0, start_utc="2021-03-04T05:06:07Z",
                     length_m=400.0)
    rec = RecordingParams(camera={"width": 32, "height": 16}, drop_rate=0.01, corrupt_rate=0.005)
    simulate_and_record("d", spec, VEHICLE, rec, out, dataset="kia")
    return out


def _two_pass(raw: Path, out: Path) -> bytes:
    """can_quality.json as the decode stage wrote it before: decode, then read + decode the log again."""
    decode_drive(raw, VEHICLE, out)
    can_quality_drive(raw, VEHICLE, out)
    return (out / CAN_QUALITY).read_bytes()


def test_log_is_read_once_per_decode(sim_drive: Path, tmp_path: Path,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """One open of the log by the candump reader, no read_frames (the whole-log reader) at all.

    (detect_format's 64 KiB sniff of the head, which the decode always did, is not a read of the log.)"""
    opened: list[str] = []
    whole: list[str] = []
    real_open, real_read = candump.open_input, frames_read.read_frames

    def counting_open(source: Any, name: str | None = None) -> Any:
        opened.append(str(source))
        return real_open(source, name)

    def counting_read(path: Any, *a: Any, **kw: Any) -> Any:
        whole.append(str(path))
        return real_read(path, *a, **kw)

    monkeypatch.setattr(candump, "open_input", counting_open)
    monkeypatch.setattr(frames_read, "read_frames", counting_read)
    decode_drive_with_quality(sim_drive, VEHICLE, tmp_path / "one")
    assert opened == [str(sim_drive / "can.log")]
    assert whole == []
    assert (tmp_path / "one" / CAN_QUALITY).exists()

    opened.clear()
    _two_pass(sim_drive, tmp_path / "two")  # the old way reads it twice: this is what the counting sees
    assert len(opened) == 2 and whole == [str(sim_drive / "can.log")]


@pytest.mark.parametrize(("chunk_frames", "chunk_bytes"),
                         [(5_000_000, None), (2_000, 16_384), (7_000, 65_536), (300, 4_096)])
def test_quality_json_equals_two_pass(sim_drive: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                      chunk_frames: int, chunk_bytes: int | None) -> None:
    """Byte-identical can_quality.json: the whole log in one chunk, and over many small chunks (streams,
    counters and gaps cut between them: the running statistics carry over)."""
    want = _two_pass(sim_drive, tmp_path / "two")
    if chunk_bytes is not None:  # small text chunks: many GroupedFrames parts, streams cut between them
        monkeypatch.setattr(candump, "_CHUNK_BYTES", chunk_bytes)
    decode_drive_with_quality(sim_drive, VEHICLE, tmp_path / "one", chunk_frames=chunk_frames)
    got = (tmp_path / "one" / CAN_QUALITY).read_bytes()
    assert got == want
    q = json.loads(got)
    assert q["totals"]["counter_jumps"] > 0 and q["totals"]["unparsable_lines"] > 0
    assert q["accounting"]["balanced"]


def test_mixed_keys_and_late_frames(sim_drive: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two ids as standard and extended frames, a short frame, and frames earlier than the ones before
    them, cut across chunks: the same JSON as the two-pass way (which sorts the whole table by time).
    The streams with late frames are recomputed from a second read; SAS11's (two keys, one short frame,
    no late frame) is folded in chunk by chunk."""
    lines = (sim_drive / "can.log").read_text().splitlines()
    stamps = [ln.split(")")[0] + ")" for ln in lines if ln.startswith("(")]
    extra = {300: f"{stamps[300]} can0 00000220#0102030405060708",  # ESP12's id as an extended frame
             900: f"{stamps[100]} can0 220#0011223344556677",  # far back in time, in a later chunk
             1500: f"{stamps[1500]} can0 2B0#01",  # short SAS11
             1700: f"{stamps[1700]} can0 000002B0#0102030405",  # SAS11's id as an extended frame
             2500: f"{stamps[10]} can0 251#0000000000000000"}
    for at in sorted(extra, reverse=True):
        lines.insert(at, extra[at])
    raw = tmp_path / "raw"
    raw.mkdir()
    (raw / "can.log").write_text("\n".join(lines) + "\n")
    want = _two_pass(raw, tmp_path / "two")
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 8_192)
    recomputed: list[tuple[str, int]] = []
    real_finish = ChunkedStreams.finish

    def finish(self: ChunkedStreams, plans: Any) -> None:
        real_finish(self, plans)
        recomputed.extend(self.recomputed)

    monkeypatch.setattr(ChunkedStreams, "finish", finish)
    decode_drive_with_quality(raw, VEHICLE, tmp_path / "one", chunk_frames=500)
    got = (tmp_path / "one" / CAN_QUALITY).read_bytes()
    assert got == want
    assert ("can0", 0x220) in recomputed  # its late frame: the stream is recomputed from a second read
    assert ("can0", 0x2B0) not in recomputed
    q = json.loads(got)
    assert q["totals"]["short_frames"] >= 1
    assert any("earlier" in n for n in q["parse"]["notes"])


def test_frames_tables_give_the_same_section(sim_drive: Path) -> None:
    """Inputs other than candump reach ChunkedStreams as frames tables: the same section as can_quality."""
    from pipeline.dbc import decode_frames
    from pipeline.frames.read import read_frames
    from pipeline.quality import can_quality, stale_s_from_vehicle
    from pipeline.quality.can import can_quality_streams
    from pipeline.vehicle.dbcs import vehicle_dbcs

    dbcs = vehicle_dbcs(VEHICLE)
    frames, report = read_frames(sim_drive / "can.log")
    decoded = decode_frames(frames, dbcs)
    stale = stale_s_from_vehicle(VEHICLE)
    want = can_quality(frames, report, dbcs, stale_s_by_message=stale, decoded=decoded)
    streams = ChunkedStreams(dbcs, stale_s_by_message=stale)
    half = frames.height // 2
    streams.add(frames.slice(0, half))
    streams.add(frames.slice(half))
    got = can_quality_streams(streams, report, dbcs, decoded=decoded, stale_s_by_message=stale)
    assert json.dumps(got) == json.dumps(want)
