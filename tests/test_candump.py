"""candump readers against independent producers.

Log format: python-can 4.6's CanutilsLogWriter writes the files (and its CanutilsLogReader is a second
oracle); the lines of can-utils' lib.h documentation and lines built with lib.c's printf formats cover
what python-can does not write. Console format: lines built with candump.c/lib.c's printf formats
("%010ld.%06ld", "%*s", "%03X", " [%d] ", "[%02d] ", " %02X", " remote request", "ERRORFRAME", ...).
"""

from __future__ import annotations

import gzip
import random
from datetime import datetime
from decimal import Decimal
from pathlib import Path
from zoneinfo import ZoneInfo

import can
import numpy as np
import polars as pl
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.frames import candump
from pipeline.frames.candump import read_candump_console, read_candump_log, sniff_candump
from pipeline.frames.schema import FRAMES_SCHEMA, FrameReadError

FD_LENGTHS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]
CAN_ERR_FLAG = 0x20000000


# ------------------------------------------------------------------------------------------ helpers


def random_messages(rng: random.Random, n: int, t0: float = 1_600_000_000.0) -> list[can.Message]:
    """A mix of classic std/ext, CAN FD, remote and error frames on three channels, rx and tx."""
    msgs = []
    t = t0
    for _ in range(n):
        t += rng.uniform(1e-6, 0.01)
        kind = rng.random()
        channel = rng.choice(["can0", "vcan1", 2])
        ext = rng.random() < 0.3
        can_id = rng.randrange(1 << 29) if ext else rng.randrange(1 << 11)
        common = dict(timestamp=t, channel=channel, is_rx=rng.random() < 0.8)
        if kind < 0.05:
            msgs.append(can.Message(is_error_frame=True, **common))
        elif kind < 0.1:
            msgs.append(
                can.Message(
                    arbitration_id=can_id,
                    is_extended_id=ext,
                    is_remote_frame=True,
                    dlc=rng.randrange(9),
                    **common,
                )
            )
        elif kind < 0.3:
            data = bytes(rng.randrange(256) for _ in range(rng.choice(FD_LENGTHS)))
            msgs.append(
                can.Message(
                    arbitration_id=can_id,
                    is_extended_id=ext,
                    is_fd=True,
                    bitrate_switch=rng.random() < 0.5,
                    error_state_indicator=rng.random() < 0.2,
                    data=data,
                    **common,
                )
            )
        else:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
            msgs.append(can.Message(arbitration_id=can_id, is_extended_id=ext, data=data, **common))
    return msgs


def write_python_can(path: Path, msgs: list[can.Message]) -> None:
    with can.CanutilsLogWriter(str(path)) as writer:
        for m in msgs:
            writer.on_message_received(m)


def written_ns(ts: float) -> int:
    """The timestamp python-can wrote ('%f', 6 decimals), as exact integer ns via Decimal."""
    return int(Decimal(f"{ts:f}") * 10**9)


def channel_name(ch) -> str:
    return f"can{ch}" if isinstance(ch, int) else ch


def expected_table(msgs: list[can.Message]) -> pl.DataFrame:
    data = [m for m in msgs if not m.is_error_frame and not m.is_remote_frame]
    return pl.DataFrame(
        {
            "t_ns": [written_ns(m.timestamp) for m in data],
            "bus": [channel_name(m.channel) for m in data],
            "id": [m.arbitration_id for m in data],
            "extended": [m.is_extended_id for m in data],
            "fd": [m.is_fd for m in data],
            "dlc": [len(m.data) for m in data],
            "data": [bytes(m.data) for m in data],
        },
        schema=FRAMES_SCHEMA,
    )


def assert_frames_equal(got: pl.DataFrame, want: pl.DataFrame) -> None:
    assert got.schema == want.schema
    assert got.height == want.height
    for col in want.columns:
        a, b = got[col].to_list(), want[col].to_list()
        if a != b:
            i = next(k for k, (x, y) in enumerate(zip(a, b, strict=True)) if x != y)
            raise AssertionError(f"column {col} differs first at row {i}: {a[i]!r} != {b[i]!r}")


@pytest.fixture(scope="module")
def pycan_log(tmp_path_factory) -> tuple[Path, list[can.Message]]:
    path = tmp_path_factory.mktemp("pycan") / "drive.log"
    msgs = random_messages(random.Random(7), 4000)
    write_python_can(path, msgs)
    return path, msgs


# ------------------------------------------------------------------------------ log: python-can oracle


def test_python_can_writer_roundtrip(pycan_log):
    path, msgs = pycan_log
    text = path.read_text()
    assert " R\n" in text and " T\n" in text and "##" in text and "20000080#\n" in text  # what 4.6.1 writes
    df, rep = read_candump_log(path)
    assert_frames_equal(df, expected_table(msgs))
    assert rep.remote == sum(m.is_remote_frame for m in msgs)
    assert rep.error_frames == sum(m.is_error_frame for m in msgs)
    assert rep.bad == 0 and rep.bad_lines == []
    assert rep.records == len(msgs) and rep.frames == df.height
    tx = sum(not m.is_rx for m in msgs if not m.is_remote_frame and not m.is_error_frame)
    assert any(note.startswith(f"{tx} frames are marked as transmitted") for note in rep.notes)


def test_agrees_with_python_can_reader(pycan_log):
    path, _ = pycan_log
    df, _ = read_candump_log(path)
    theirs = [m for m in can.CanutilsLogReader(str(path)) if not m.is_error_frame and not m.is_remote_frame]
    assert df.height == len(theirs)
    assert df["id"].to_list() == [m.arbitration_id for m in theirs]
    assert df["extended"].to_list() == [m.is_extended_id for m in theirs]
    assert df["fd"].to_list() == [m.is_fd for m in theirs]
    assert df["data"].to_list() == [bytes(m.data) for m in theirs]
    assert df["bus"].to_list() == [m.channel for m in theirs]
    us = np.array([round(m.timestamp * 1e6) for m in theirs], np.int64)
    assert np.abs(df["t_ns"].to_numpy() // 1000 - us).max() <= 1  # float reader vs exact


def test_gzip_path_and_bytes_match_plain(pycan_log, tmp_path):
    path, msgs = pycan_log
    plain, _ = read_candump_log(path)
    gz = tmp_path / "drive.log.gz"
    gz.write_bytes(gzip.compress(path.read_bytes()))
    from_gz, rep = read_candump_log(gz)
    assert_frames_equal(from_gz, plain)
    assert rep.source == str(gz)
    from_bytes, rep = read_candump_log(gzip.compress(path.read_bytes()), name="upload")
    assert_frames_equal(from_bytes, plain)
    assert rep.source == "upload"
    # two concatenated gzip members (cat a.gz b.gz) read through
    raw = path.read_bytes()
    half = raw.index(b"\n", len(raw) // 2) + 1
    two, _ = read_candump_log(gzip.compress(raw[:half]) + gzip.compress(raw[half:]))
    assert_frames_equal(two, plain)


def test_truncated_gzip_keeps_the_prefix_and_says_so(pycan_log, tmp_path):
    path, _ = pycan_log
    full, _ = read_candump_log(path)
    comp = gzip.compress(path.read_bytes())
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(comp[: len(comp) // 2])
    df, rep = read_candump_log(cut)
    assert 0 < df.height < full.height
    assert rep.bad <= 1  # at most the line the cut went through
    prefix = full.head(df.height)
    if rep.bad:  # the cut line parsed as bad (a partial payload can still look valid: then it's a frame)
        assert rep.bad_lines == [rep.records]
    assert_frames_equal(df.head(df.height - 1), prefix.head(df.height - 1))
    assert any("truncated" in n for n in rep.notes)


def test_python_can_relative_clock_across_decades(tmp_path):
    """python-can writes '%f' timestamps: (0.5), (10.5), (100.5): each width is its own header layout."""
    msgs = random_messages(random.Random(11), 3000, t0=0.0)
    for k, m in enumerate(msgs):
        m.timestamp = 0.05 * k**1.5  # 0 .. ~8000 s: 1 to 4 integer digits
    path = tmp_path / "vcan.log"
    write_python_can(path, msgs)
    df, rep = read_candump_log(path)
    assert_frames_equal(df, expected_table(msgs))
    assert rep.bad == 0
    assert any("not UTC epoch" in n for n in rep.notes)


def test_chunk_boundaries_do_not_change_the_result(pycan_log, monkeypatch):
    path, msgs = pycan_log
    # add lines only the tolerant path reads, so residual merging across chunks is exercised too
    lines = path.read_text().splitlines(keepends=True)
    rng = random.Random(3)
    mutated = []
    for ln in lines:
        r = rng.random()
        if r < 0.05:
            ln = ln.replace(" ", "  ", 1)  # candump pads interface names ("%*s")
        elif r < 0.1:
            ln = ln.replace("\n", "\r\n")
        mutated.append(ln)
    data = "".join(mutated).encode()
    want = expected_table(msgs)
    df, rep = read_candump_log(data)
    assert_frames_equal(df, want)
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 100)  # smaller than many lines: the buffer must grow
    df_small, rep_small = read_candump_log(data)
    assert_frames_equal(df_small, want)
    assert rep_small.to_dict() == rep.to_dict()


# ----------------------------------------------------------------------------- log: format details


def test_exact_timestamps_where_float_fails():
    src = (
        "(1600000000.999999) can0 123#00\n"
        "(1700000000.000001) can0 123#01\n"
        "(1600000000.123456789) can0 123#02\n"
        "(0.5) can0 123#03\n"
        "(9223372035.999999999) can0 123#04\n"
        "(1600000000.1234567891) can0 123#05\n"  # more than 9 digits: truncated to ns
    )
    df, rep = read_candump_log(src.encode())
    assert df["t_ns"].to_list() == [
        1_600_000_000_999_999_000,
        1_700_000_000_000_001_000,
        1_600_000_000_123_456_789,
        500_000_000,
        9_223_372_035_999_999_999,
        1_600_000_000_123_456_789,
    ]
    # the same numbers through float are off: the reason the reader never uses it
    assert int(float("1600000000.999999") * 1e9) != 1_600_000_000_999_999_000
    assert int(float("1700000000.000001") * 1e9) != 1_700_000_000_000_001_000
    assert rep.bad == 0


def test_lib_h_documented_frames():
    """Every example of can-utils lib.h's parse_canframe docs, plus a CAN XL line (not representable)."""
    cases = [
        ("123#", dict(id=0x123, extended=False, fd=False, data=b"")),
        ("12345678#", dict(id=0x12345678, extended=True, fd=False, data=b"")),
        ("123#R", "remote"),
        ("123#R0", "remote"),
        ("123#R7", "remote"),
        ("123#R8_9", "remote"),
        ("7A1#r", "remote"),
        ("123#00", dict(id=0x123, extended=False, fd=False, data=b"\x00")),
        (
            "123#1122334455667788",
            dict(id=0x123, extended=False, fd=False, data=bytes.fromhex("1122334455667788")),
        ),
        (
            "123#1122334455667788_E",
            dict(id=0x123, extended=False, fd=False, data=bytes.fromhex("1122334455667788")),
        ),
        (
            "123#11.22.33.44.55.66.77.88",
            dict(id=0x123, extended=False, fd=False, data=bytes.fromhex("1122334455667788")),
        ),
        (
            "123#11.2233.44556677.88",
            dict(id=0x123, extended=False, fd=False, data=bytes.fromhex("1122334455667788")),
        ),
        ("32345678#112233", "error"),
        ("123##0112233", dict(id=0x123, extended=False, fd=True, data=bytes.fromhex("112233"))),
        ("123##1112233", dict(id=0x123, extended=False, fd=True, data=bytes.fromhex("112233"))),
        ("123##2112233", dict(id=0x123, extended=False, fd=True, data=bytes.fromhex("112233"))),
        ("123##3", dict(id=0x123, extended=False, fd=True, data=b"")),
        ("80000123#AA", dict(id=0x123, extended=True, fd=False, data=b"\xaa")),  # EFF flag printed: masked
        ("45123#81:00:12345678#11223344.556677", "bad"),
    ]
    src = "".join(f"(1600000000.{i:06d}) can0 {frame}\n" for i, (frame, _) in enumerate(cases)).encode()
    df, rep = read_candump_log(src)
    frames = [(i, c) for i, (_, c) in enumerate(cases) if isinstance(c, dict)]
    assert df.height == len(frames)
    for row, (i, want) in zip(df.iter_rows(named=True), frames, strict=True):
        assert row["t_ns"] == 1_600_000_000 * 10**9 + i * 1000
        for key, value in want.items():
            assert row[key] == value, (cases[i][0], key)
        assert row["dlc"] == len(want["data"])
    assert rep.remote == 5 and rep.error_frames == 1
    assert rep.bad_lines == [len(cases)]


def test_bad_lines_are_counted_with_their_numbers():
    lines = [
        b"(1600000000.000001) can0 123#11",  # 1
        b"",  # 2 blank
        b"# a comment",  # 3
        b"hello world",  # 4 bad
        b"(1600000000.000005) can0 124#1122",  # 5
        b"   \t",  # 6 blank
        b"(1600000000.000007) can0 125#112",  # 7 bad: odd hex
        b"(1600000000.000008) can0 126#33\r",  # 8 CRLF
        b"(1600000000.000009) can0 127#001122334455667788",  # 9 bad: 9 bytes classic
        b"DROPCOUNT: dropped 3 CAN frames on 'can0' socket (total drops 3)",  # 10
        b"(1600000000.000011) can0 800#00",  # 11 bad: 3-digit id beyond 11 bits
        b"(1600000000.000012) can0 12G#00",  # 12 bad: not hex
        b"(1600000000.000013) can\xc3\xa40 128#00",  # 13 bad: non-ASCII interface
        b"(1600000000.000014) can0 129#44",  # 14 last line, no newline
    ]
    df, rep = read_candump_log(b"\n".join(lines), name="x.log")
    assert df["id"].to_list() == [0x123, 0x124, 0x126, 0x129]
    assert df["t_ns"].to_list()[-1] == 1_600_000_000_000_014_000
    assert rep.bad_lines == [4, 7, 9, 11, 12, 13]
    assert rep.bad_examples == [
        "hello world",
        "(1600000000.000007) can0 125#112",
        "(1600000000.000009) can0 127#001122334455667788",
        "(1600000000.000011) can0 800#00",
        "(1600000000.000012) can0 12G#00",
    ]
    assert rep.records == 4 + 6
    assert any("1 comment lines" in n for n in rep.notes)
    assert any("3 CAN frames dropped" in n for n in rep.notes)


def test_nothing_parses_raises_naming_file_and_line(tmp_path):
    path = tmp_path / "wrong.log"
    path.write_text("date Mon May 27 10:21:18 2019\nbase hex  timestamps absolute\n")
    with pytest.raises(FrameReadError) as exc:
        read_candump_log(path)
    msg = str(exc.value)
    assert str(path) in msg and "line 1" in msg and "date Mon May 27" in msg


def test_empty_and_comment_only_inputs_give_empty_tables(tmp_path):
    path = tmp_path / "empty.log"
    path.write_bytes(b"")
    df, rep = read_candump_log(path)
    assert df.height == 0 and df.schema == pl.Schema(FRAMES_SCHEMA)
    assert "empty input" in rep.notes
    df, rep = read_candump_log(b"# only a comment\n\n")
    assert df.height == 0 and rep.bad == 0 and rep.records == 0
    with pytest.raises(FrameReadError, match="no such file"):
        read_candump_log(tmp_path / "missing.log")


def test_trailing_whitespace_crlf_and_direction_column():
    src = (
        b"(1600000000.000001) can0 123#11   \r\n"
        b"(1600000000.000002) can0 124#22\t\n"
        b"(1600000000.000003) can0 125#33 T\r\n"
        b"(1600000000.000004) can0 126# R\n"
        b"(1600000000.000005) can0 127#R R\r\n"
    )
    df, rep = read_candump_log(src)
    assert df["id"].to_list() == [0x123, 0x124, 0x125, 0x126]
    assert df["data"].to_list() == [b"\x11", b"\x22", b"\x33", b""]
    assert rep.remote == 1 and rep.bad == 0
    assert any(n.startswith("1 frames are marked as transmitted") for n in rep.notes)


def test_relative_clock_is_noted():
    df, rep = read_candump_log(b"(000.000000) can0 123#00\n(000.010000) can0 123#01\n")
    assert df["t_ns"].to_list() == [0, 10_000_000]
    assert any("not UTC epoch" in n for n in rep.notes)


def test_tolerant_layouts_read_like_canonical(pycan_log):
    """Lines that only the regex path reads (tabs, padding, lower-case hex) give the same frames."""
    path, msgs = pycan_log
    want = expected_table(msgs)
    text = path.read_text()
    loose = text.replace(") ", ")\t ").lower()
    df, rep = read_candump_log(loose.encode())
    assert_frames_equal(df, want)
    assert rep.bad == 0


# ------------------------------------------------------------------------- log: property-based test

JUNK = [
    "garbage",
    "(1600000000.000001) can0 123#0",
    "(1600000000.000001) can0 123#001122334455667788",
    "(16000000x0.000001) can0 123#00",
    "can0 123#00",
    "(1600000000.000001) can0 123",
    "(1600000000.000001) can0 1234#R9",
    "(1600000000.000001) can0 123##G00",
    "(1600000000.000001) can0 123#00 X",
    "(99999999999.000001) can0 123#00",
]


def lib_c_log_line(
    t_s: int, t_us: int, bus: str, can_id: int, ext: bool, fd: bool, flags: int, data: bytes
) -> str:
    """A log line as candump writes it: "(%010ld.%06ld) %*s " + sprint_canframe (lib.c)."""
    frame = f"{can_id:08X}#" if ext else f"{can_id:03X}#"
    if fd:
        frame += f"#{flags:X}"
    frame += data.hex().upper()
    return f"({t_s:010d}.{t_us:06d}) {bus} {frame}"


frame_st = st.tuples(
    st.integers(0, 4_000_000_000),
    st.integers(0, 999_999),
    st.sampled_from(["can0", "can1", "vcan0", "slcan12"]),
    st.booleans(),
    st.booleans(),
    st.integers(0, 15),
    st.integers(0, 64),
    st.integers(0, 2**32 - 1),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    frames=st.lists(frame_st, min_size=1, max_size=40),
    junk=st.lists(st.tuples(st.integers(0, 40), st.sampled_from(JUNK)), max_size=6),
    suffix=st.sampled_from(["", " R", " T", "\r", " T\r"]),
)
def test_property_random_frames_and_junk(frames, junk, suffix):
    lines, want = [], []
    for t_s, t_us, bus, ext, fd, flags, n, seed in frames:
        n = n if fd else min(n, 8)
        rnd = random.Random(seed)
        data = bytes(rnd.randrange(256) for _ in range(n))
        can_id = rnd.randrange(1 << 29) if ext else rnd.randrange(1 << 11)
        if ext and can_id & CAN_ERR_FLAG:
            can_id &= ~CAN_ERR_FLAG
        lines.append(lib_c_log_line(t_s, t_us, bus, can_id, ext, fd, flags, data) + suffix)
        want.append((t_s * 10**9 + t_us * 1000, bus, can_id, ext, fd, n, data))
    for pos, text in sorted(junk, reverse=True):
        lines.insert(min(pos, len(lines)), text)
    bad = [i + 1 for i, ln in enumerate(lines) if ln in JUNK]
    df, rep = read_candump_log(("\n".join(lines) + "\n").encode())
    assert df.rows() == want
    assert rep.bad_lines == bad


# ----------------------------------------------------------------------------------- console format


def long_frame(
    can_id: int, *, ext=False, fd=False, data=b"", remote=False, err=False, dlc=None, ascii_view=False
):
    """lib.c snprintf_long_canframe: ids at fixed columns, " [%d] " / "[%02d] ", " %02X" per byte."""
    buf = [" "] * 15
    if err or ext:
        buf[0:8] = f"{can_id:08X}"
        offset = 10
    else:
        buf[0:3] = f"{can_id:03X}"
        offset = 5
    n = len(data)
    if not fd:
        buf[offset + 1 : offset + 4] = f"{{{dlc:X}}}" if dlc is not None else f"[{n if not remote else 0}]"
        if remote:
            return "".join(buf[: offset + 5]) + " remote request"
    else:
        buf[offset : offset + 4] = f"[{n:02d}]"
    out = "".join(buf[: offset + 5]) + "".join(f" {b:02X}" for b in data)
    if err:
        out += "ERRORFRAME".rjust(3 * (8 - n) + 13)  # "%*s"
    elif ascii_view and n <= 8:
        out += "'".rjust(3 * (8 - n) + 4) + "".join(chr(b) if 0x1F < b < 0x7F else "." for b in data) + "'"
    return out


def console_line(ts: str, dev: str, frame: str, *, devlen=4, extra: str | None = None) -> str:
    """candump.c: printf(" %s", ""), timestamp, printf(" %s", ""), "%*s" device, ["  RX - -"], "  ", frame."""
    return " " + ts + " " + dev.rjust(devlen) + (f"  {extra}" if extra else "") + "  " + frame


def console_fixture(rng: random.Random, n: int):
    """Absolute (sec, usec) times and frames, with the expected table rows and record kinds."""
    t = 1_558_952_478 * 10**6
    rows, recs = [], []
    for _ in range(n):
        t += rng.randrange(1, 20_000)
        r = rng.random()
        ext = rng.random() < 0.3
        cid = rng.randrange(1 << 29) if ext else rng.randrange(1 << 11)
        if r < 0.05:
            recs.append((t, "error", long_frame(CAN_ERR_FLAG | 4, err=True, data=bytes(8))))
        elif r < 0.1:
            recs.append((t, "remote", long_frame(cid, ext=ext, remote=True)))
        else:
            fd = r < 0.3
            n_bytes = rng.choice(FD_LENGTHS) if fd else rng.randrange(9)
            data = bytes(rng.randrange(256) for _ in range(n_bytes))
            recs.append((t, "frame", long_frame(cid, ext=ext, fd=fd, data=data)))
            rows.append((t, "can0", cid, ext, fd, n_bytes, data))
    return recs, rows


def test_console_absolute_ta():
    recs, rows = console_fixture(random.Random(1), 500)
    text = "\n".join(console_line(f"({t // 10**6:010d}.{t % 10**6:06d})", "can0", f) for t, _, f in recs)
    df, rep = read_candump_console(text.encode())
    assert df.rows() == [(t * 1000, *rest) for t, *rest in rows]
    assert rep.remote == sum(k == "remote" for _, k, _ in recs)
    assert rep.error_frames == sum(k == "error" for _, k, _ in recs)
    assert rep.bad == 0


def test_console_brief_examples():
    lines = [
        " (1558952478.123456)  can0  1F4   [8]  00 11 22 33 44 55 66 77",
        " (1558952478.223456)  can0  123  [12]  00 11 22 33 44 55 66 77 88 99 AA BB",
        " (1558952478.323456)  can0  123   [8]  remote request",
        " (1558952478.423456)  can0  12345678   [2]  DE AD",
        " (1558952478.523456)  can0  RX - -  1F4   [1]  01",
        " (1558952478.623456)  can0  TX B E  123  [03]  11 22 33",
        " (1558952478.723456)  can0  20000080   [8]  00 00 00 00 00 00 00 00   ERRORFRAME",
        "\tbus-error",
        "\terror-counter-tx-rx{{0}{0}}",
        " (1558952478.823456)  can0  321   {B}  11 22 33 44 55 66 77 88",
        " (1558952478.923456)  can0  14B0DC51   [8]  4A 94 E8 2A EC 58 55 62   'J..*.XUb'",
        " (1558952479.023456)  can0       123   [3]  11 22 33",  # CANLIB_VIEW_INDENT_SFF
        "\x1b[1m\x1b[34m (1558952479.123456)  can0  7FF   [0] \x1b[0m",  # candump -c colours
        " (1558952479.223456)  can0    5  [1] 42",  # old lib.c: "%3X  [%d]"
    ]
    df, rep = read_candump_console("\n".join(lines).encode())
    assert df["id"].to_list() == [
        0x1F4,
        0x123,
        0x12345678,
        0x1F4,
        0x123,
        0x321,
        0x14B0DC51,
        0x123,
        0x7FF,
        0x5,
    ]
    assert df["fd"].to_list() == [False, True, False, False, True, False, False, False, False, False]
    assert df["extended"].to_list() == [False, False, True, False, False, False, True, False, False, False]
    assert df["dlc"].to_list() == [8, 12, 2, 1, 3, 8, 8, 3, 0, 1]
    assert df["data"][1] == bytes.fromhex("00112233445566778899AABB")
    assert df["t_ns"][0] == 1_558_952_478_123_456_000
    assert rep.remote == 1 and rep.error_frames == 1 and rep.bad == 0
    assert any("2 error-frame description lines" in n for n in rep.notes)
    assert any("1 frames are marked as transmitted" in n for n in rep.notes)


@pytest.mark.parametrize("tz", ["UTC", "Europe/Berlin", "America/New_York"])
def test_console_wall_clock_tA(tz):
    recs, rows = console_fixture(random.Random(2), 200)
    zone = ZoneInfo(tz)

    def stamp(t_us):
        local = datetime.fromtimestamp(t_us // 10**6, zone).strftime("%Y-%m-%d %H:%M:%S")
        return f"({local}.{t_us % 10**6:06d})"

    text = "\n".join(console_line(stamp(t), "can0", f) for t, _, f in recs)
    df, rep = read_candump_console(text.encode(), tz=tz)
    assert df["t_ns"].to_list() == [t * 1000 for t, *_ in rows]
    assert any(tz in n and "local time" in n for n in rep.notes)


def test_console_wall_clock_dst_ambiguity_is_noted():
    # 2023-10-29 02:30 happens twice in Europe/Berlin; candump prints the same text both times
    text = " (2023-10-29 02:30:00.000000)  can0  123   [1]  01\n"
    df, rep = read_candump_console(text.encode(), tz="Europe/Berlin")
    assert (
        df["t_ns"][0]
        == int(datetime(2023, 10, 29, 2, 30, tzinfo=ZoneInfo("Europe/Berlin")).timestamp()) * 10**9
    )
    assert any("repeated DST hour" in n for n in rep.notes)
    with pytest.raises(ValueError, match="unknown time zone"):
        read_candump_console(text.encode(), tz="Mars/Olympus")


def test_console_delta_td():
    recs, rows = console_fixture(random.Random(3), 300)
    t0 = recs[0][0]
    lines, last = [], None
    for t, _, f in recs:  # candump.c: diff to the previous frame, first one 0
        d = 0 if last is None else t - last
        last = t
        lines.append(console_line(f"({d // 10**6:03d}.{d % 10**6:06d})", "can0", f))
    df, rep = read_candump_console("\n".join(lines).encode())
    assert df["t_ns"].to_list() == [(t - t0) * 1000 for t, *_ in rows]
    assert df.rows() == [((t - t0) * 1000, *rest) for t, *rest in rows]
    assert any("-td deltas" in n for n in rep.notes)


def test_console_zero_based_tz_and_override():
    recs, rows = console_fixture(random.Random(4), 300)
    t0 = recs[0][0]
    lines = [console_line(f"({(t - t0) // 10**6:03d}.{(t - t0) % 10**6:06d})", "can0", f) for t, _, f in recs]
    src = "\n".join(lines).encode()
    df, rep = read_candump_console(src)
    assert df["t_ns"].to_list() == [(t - t0) * 1000 for t, *_ in rows]
    assert any("-tz offsets" in n for n in rep.notes)
    summed, _ = read_candump_console(src, relative="delta")
    offsets = np.array([(t - t0) * 1000 for t, *_ in recs])
    kept = [i for i, (_, k, _) in enumerate(recs) if k == "frame"]
    assert summed["t_ns"].to_list() == np.cumsum(offsets)[kept].tolist()


def test_console_without_timestamps_needs_period():
    recs, rows = console_fixture(random.Random(5), 100)
    text = "\n".join(console_line("", "can0", f) for _, _, f in recs).encode()
    with pytest.raises(FrameReadError, match="period_s"):
        read_candump_console(text)
    df, rep = read_candump_console(text, period_s=0.01)
    assert df["t_ns"].to_list() == [i * 10_000_000 for i in range(len(rows))]
    assert df.drop("t_ns").rows() == [r[1:] for r in rows]
    assert any("synthetic" in n for n in rep.notes)


def test_console_bad_lines_and_multi_bus():
    lines = [
        console_line("(1558952478.000001)", "can0", long_frame(0x100, data=b"\x01"), devlen=5),  # 1
        console_line("(1558952478.000002)", "vcan1", long_frame(0x101, data=b"\x02"), devlen=5),  # 2
        "this is not candump",  # 3
        console_line("(1558952478.000004)", "can0", "100   [2]  01", devlen=5),  # 4: 1 byte, [2] declared
        "",  # 5
        console_line("(1558952478.000006)", "can0", "100   [8]  10101010 01010101", devlen=5),  # 6: -i binary
        console_line("(1558952478.000007)", "can0", long_frame(0x102, data=b"\x03"), devlen=5),  # 7
        "\tstray tab line",  # 8: not after an error frame
    ]
    df, rep = read_candump_console("\n".join(lines).encode())
    assert df["bus"].to_list() == ["can0", "vcan1", "can0"]
    assert df["id"].to_list() == [0x100, 0x101, 0x102]
    assert rep.bad_lines == [3, 4, 6, 8]
    assert rep.bad_examples[0] == "this is not candump"
    with pytest.raises(FrameReadError, match="line 1"):
        read_candump_console(b"nothing\nhere\n")


# ------------------------------------------------------------------------------------------ sniffing


def test_sniff(pycan_log):
    path, _ = pycan_log
    head = path.read_bytes()[:4096]
    assert sniff_candump(head) == "candump"
    assert sniff_candump(gzip.compress(path.read_bytes())[:4096]) == "candump"
    console = " (1558952478.123456)  can0  1F4   [8]  00 11 22 33 44 55 66 77\n" * 5
    assert sniff_candump(console.encode()) == "candump-console"
    assert sniff_candump(b"  can0  1F4   [2]  00 11\n  can0  1F4   [2]  00 11\n") == "candump-console"
    assert sniff_candump(b"date Mon May 27 10:21:18 2019\nbase hex timestamps absolute\n") is None
    assert sniff_candump(b"Time Stamp,ID,Extended,Dir,Bus,LEN,D1\n") is None
    assert sniff_candump(b"") is None


# ----------------------------------------------------------------------------------------- large logs


@pytest.mark.slow
def test_a_large_log_reads_exactly_across_its_chunks():
    """200k lines (several 2 MiB text chunks of the vectorised reader) come back frame for frame: time, id,
    bus, payload, in file order. Lines per second are measured by bench/decode_bench.py, not here."""
    rng = np.random.default_rng(0)
    n = 200_000
    t = 1_600_000_000_000_000 + np.cumsum(rng.integers(50, 400, n))
    ids = rng.choice(np.array([0x2B0, 0x4B0, 0x220, 0x251]), n)
    data = rng.integers(0, 256, (n, 8), dtype=np.uint8)
    text = "".join(
        f"({t[i] // 10**6}.{t[i] % 10**6:06d}) can{i % 2} {ids[i]:03X}#{data[i].tobytes().hex().upper()}\n"
        for i in range(n)
    ).encode()
    assert len(text) > 3 * candump._CHUNK_BYTES
    df, rep = read_candump_log(text)
    assert df.height == n and rep.bad_lines == []
    np.testing.assert_array_equal(df["t_ns"].to_numpy(), t * 1000)
    np.testing.assert_array_equal(df["id"].to_numpy(), ids)
    assert df["bus"].to_list() == [f"can{i % 2}" for i in range(n)]
    assert not df["extended"].any() and not df["fd"].any() and (df["dlc"] == 8).all()
    assert df["data"].to_list() == [bytes(row) for row in data]


def test_console_records_in_a_minority_timestamp_mode_are_bad():
    lines = [
        " (1558952478.000001)  can0  100   [1]  01",
        " (1558952478.000002)  can0  100   [1]  02",
        " (000.000003)  can0  100   [1]  03",  # -tz line in a -ta file
        " (99999999999.000004)  can0  100   [1]  04",  # seconds beyond int64 ns
        "  can0  100   [1]  05",  # no timestamp at all
    ]
    df, rep = read_candump_console("\n".join(lines).encode())
    assert df["t_ns"].to_list() == [1_558_952_478_000_001_000, 1_558_952_478_000_002_000]
    assert rep.bad_lines == [3, 4, 5]
    assert rep.bad_examples == lines[2:]  # verbatim, fetched again for lines whose text was not kept


def test_log_chunks_concatenate_to_the_whole_read(pycan_log, monkeypatch):
    """CandumpLogChunks (tables and grouped) give the frames and report of read_candump_log."""
    path, msgs = pycan_log
    lines = path.read_text().splitlines(keepends=True)
    lines.insert(100, "garbage line\n")
    lines.insert(2500, "(1600000000.5) can0 12#\n")  # tolerant path: a 2-digit id
    data = "".join(lines).encode()
    whole, rep = read_candump_log(data)
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 2048)
    chunks = candump.CandumpLogChunks(data, chunk_frames=250)
    tables = list(chunks)
    assert len(tables) > 5 and all(t.height >= 250 for t in tables[:-1])
    assert_frames_equal(pl.concat(tables), whole)
    assert chunks.report.to_dict() == rep.to_dict() and rep.bad_lines == [101]

    grouped = candump.CandumpLogChunks(data, chunk_frames=250, grouped=True)
    parts = [p for item in grouped for p in item]
    assert grouped.report.to_dict() == rep.to_dict()
    rows = []  # back to one table in file order: every group is contiguous and in file order
    for p in parts:
        for g, (bus, fid, ext) in enumerate(p.keys):
            a, b = p.bounds[g], p.bounds[g + 1]
            assert p.first[g] == p.line[a] and (p.line[a:b][1:] > p.line[a:b][:-1]).all()
            for k in range(a, b):
                n = int(p.lens[k])
                if p.views is None:
                    raw = p.mat[k, :n]
                elif p.views.ndim == 1:  # classic CAN: the payload as one 8-byte word
                    raw = p.views[k : k + 1].view(np.uint8)[:n]
                else:
                    raw = p.views[k].view(np.uint8)[4 : 4 + n]
                rows.append((int(p.line[k]), int(p.t_ns[k]), bus, fid, ext, bytes(raw)))
    rows.sort()
    assert [r[1:] for r in rows] == list(whole.select("t_ns", "bus", "id", "extended", "data").iter_rows())
