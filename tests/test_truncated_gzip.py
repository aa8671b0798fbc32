"""A damaged gzip input, one policy for every reader (pipeline/frames/common.py): keep what was read.

The bytes before a truncation (or a corruption) are read, the parse report carries a note saying so
(the quality report and `n2c decode` show the notes), and a stream damaged before its first byte of
data is an error naming the file. Checked through `read_frames` on the candump log reader (its own
streaming path), on GVRET and ASC (whole-file readers through `load_source`) and on BLF (binary), with
gzip files made here by the standard library and cut or damaged by hand.
"""

from __future__ import annotations

import gzip
import random

import can
import polars as pl
import pytest

from pipeline.frames.candump import read_candump_log
from pipeline.frames.read import detect_format, read_frames
from pipeline.frames.schema import FrameReadError

T0 = 1_700_000_000.0
TRUNCATED = "gzip stream is truncated: everything before that point was read"


def _messages(n: int, seed: int = 1) -> list[can.Message]:
    rng = random.Random(seed)
    return [
        can.Message(timestamp=T0 + k * 1e-3, arbitration_id=rng.choice([0x123, 0x2B0, 0x4B0]),
                    data=bytes(rng.randrange(256) for _ in range(8)), channel=0)
        for k in range(n)
    ]


def _candump(n: int) -> bytes:
    return "".join(
        f"({m.timestamp:.6f}) can0 {m.arbitration_id:03X}#{m.data.hex().upper()}\n" for m in _messages(n)
    ).encode()


def _gvret(n: int) -> bytes:
    rows = ["Time Stamp,ID,Extended,Dir,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8"]
    rows += [
        f"{round(m.timestamp * 1e6)},{m.arbitration_id:08X},false,Rx,0,8,"
        + ",".join(f"{b:02X}" for b in m.data)
        for m in _messages(n)
    ]
    return ("\n".join(rows) + "\n").encode()


def _pycan(tmp_path, writer_cls, suffix: str, n: int) -> bytes:
    path = tmp_path / f"whole{suffix}"
    writer = writer_cls(str(path))
    for m in _messages(n):
        writer.on_message_received(m)
    writer.stop()
    return path.read_bytes()


def _cut(data: bytes, fraction: float = 0.5) -> bytes:
    comp = gzip.compress(data, mtime=0)
    return comp[: int(len(comp) * fraction)]


def _is_prefix(part: pl.DataFrame, whole: pl.DataFrame) -> None:
    """`part` is the first rows of `whole`, but for its last row (the cut may shorten the last record)."""
    assert 0 < part.height <= whole.height
    assert part.head(part.height - 1).equals(whole.head(part.height - 1))


@pytest.mark.parametrize("lines", [300, 20_000])  # under and over the 64 KiB that format sniffing reads
def test_candump_keeps_what_was_read(tmp_path, lines):
    data = _candump(lines)
    whole, _ = read_frames(_write(tmp_path / "whole.log", data))
    cut = _write(tmp_path / "cut.log.gz", _cut(data))
    assert detect_format(cut) == "candump"
    frames, report = read_frames(cut)
    _is_prefix(frames, whole)
    assert frames.height < whole.height
    assert report.notes[0] == "format detected: candump" and TRUNCATED in report.notes
    assert report.bad <= 1  # at most the line the cut went through
    direct, direct_report = read_candump_log(cut)
    assert direct.equals(frames) and TRUNCATED in direct_report.notes


@pytest.mark.parametrize("fmt", ["gvret", "asc", "blf"])
def test_other_formats_keep_what_was_read(tmp_path, fmt):
    n = 20_000
    if fmt == "gvret":
        data, suffix = _gvret(n), ".csv"
    elif fmt == "asc":
        data, suffix = _pycan(tmp_path, can.ASCWriter, ".asc", n), ".asc"
    else:
        data, suffix = _pycan(tmp_path, can.BLFWriter, ".blf", n), ".blf"
    whole, whole_report = read_frames(_write(tmp_path / f"plain{suffix}", data))
    assert whole.height == n and whole_report.bad == 0
    cut = _write(tmp_path / f"cut{suffix}.gz", _cut(data, 0.7))
    frames, report = read_frames(cut)  # an error before the policy was one for every reader
    assert report.notes[0] == f"format detected: {fmt}" and TRUNCATED in report.notes
    _is_prefix(frames, whole)
    assert frames.height < whole.height


def test_a_corrupt_stream_keeps_what_came_before_the_damage(tmp_path):
    """A whole first gzip member, then bytes that are no gzip member: the first member's rows, exactly."""
    data = _gvret(40_000)
    half = data.index(b"\n", len(data) // 2) + 1
    whole, _ = read_frames(_write(tmp_path / "plain.csv", data))
    first, _ = read_frames(_write(tmp_path / "first.csv", data[:half]))
    comp = gzip.compress(data[:half], mtime=0)
    path = _write(tmp_path / "bad.csv.gz", comp + bytes(64) + gzip.compress(data[half:], mtime=0))
    frames, report = read_frames(path)
    corrupt = [n for n in report.notes if n.startswith("gzip stream is corrupt")]
    assert len(corrupt) == 1 and corrupt[0].startswith(
        f"gzip stream is corrupt near compressed byte {len(comp)} (")
    assert corrupt[0].endswith("): everything before that point was read")
    assert frames.equals(first) and 0 < frames.height < whole.height
    both = _write(tmp_path / "two.csv.gz", comp + gzip.compress(data[half:], mtime=0))  # cat a.gz b.gz
    assert read_frames(both)[0].equals(whole)


@pytest.mark.parametrize("name", ["gone.log.gz", "gone.csv.gz", "gone.asc.gz"])
def test_a_stream_damaged_before_its_first_byte_is_an_error(tmp_path, name):
    path = _write(tmp_path / name, gzip.compress(b"x" * 1000, mtime=0)[:10])  # the gzip header only
    with pytest.raises(FrameReadError, match=rf"{name}: gzip stream is truncated before its first byte"):
        read_frames(path)


def _write(path, data: bytes):
    path.write_bytes(data)
    return path
