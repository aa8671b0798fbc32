"""ASC / BLF / TRC / MF4 readers against files written by python-can's own writers (independent producers).

The truth is the list of `can.Message` objects handed to the writer, with timestamps constructed as
exact integer microseconds from an exact start, so every format's expected t_ns is known exactly.
"""

from __future__ import annotations

import contextlib
import gzip
import os
import time
from datetime import UTC, datetime
from zoneinfo import ZoneInfo

import can
import numpy as np
import polars as pl
import pytest

from pipeline.frames.pycan_formats import parse_asc_date, read_asc, read_blf, read_mf4, read_trc
from pipeline.frames.schema import FRAMES_SCHEMA, FrameReadError

START_S = 1_700_000_000.25  # exact in binary; ASC and BLF headers hold milliseconds
START_NS = 1_700_000_000_250_000_000
TOL_NS = 1_000  # python-can passes float64 seconds (~0.24 us); ASC/TRC files hold microseconds


@contextlib.contextmanager
def local_tz(name: str):
    """Run with the process local time zone set to `name` (python-can's text writers use local time)."""
    old = os.environ.get("TZ")
    os.environ["TZ"] = name
    time.tzset()
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("TZ", None)
        else:
            os.environ["TZ"] = old
        time.tzset()


def random_messages(seed: int, n: int = 120, *, fd: bool = True, specials: bool = True) -> list[can.Message]:
    """Random std/ext (and FD, remote, error) messages on channels 0..2 at exact integer-us times."""
    rng = np.random.default_rng(seed)
    # the first frame sits on the exact start: python-can's ASC writer stamps the triggerblock with the
    # first frame's time cut to milliseconds but writes offsets from the uncut time
    offsets_us = np.concatenate([[0], np.cumsum(rng.integers(50, 5_000, n - 1))])
    out = []
    for i in range(n):
        kind = rng.choice(["std", "ext", "fd", "remote", "error"], p=[0.45, 0.3, 0.1, 0.1, 0.05])
        if not fd and kind == "fd":
            kind = "std"
        if not specials and kind in ("remote", "error"):
            kind = "ext"
        ts = START_S + int(offsets_us[i]) / 1e6
        ch = int(rng.integers(0, 3))
        if kind == "error":
            out.append(can.Message(timestamp=ts, is_error_frame=True, channel=ch, is_extended_id=False))
            continue
        ext = kind == "ext" or (kind == "fd" and bool(rng.integers(0, 2)))
        ident = int(rng.integers(0, 0x1FFFFFFF if ext else 0x7FF))
        if kind == "remote":
            out.append(
                can.Message(
                    timestamp=ts,
                    arbitration_id=ident,
                    is_extended_id=ext,
                    is_remote_frame=True,
                    dlc=int(rng.integers(0, 9)),
                    channel=ch,
                )
            )
            continue
        length = int(rng.choice([12, 16, 20, 24, 32, 48, 64])) if kind == "fd" else int(rng.integers(0, 9))
        data = bytes(rng.integers(0, 256, length, dtype=np.uint8))
        out.append(
            can.Message(
                timestamp=ts,
                arbitration_id=ident,
                is_extended_id=ext,
                is_fd=kind == "fd",
                bitrate_switch=kind == "fd",
                data=data,
                channel=ch,
            )
        )
    return out


def expected_frames(messages: list[can.Message], channel_offset: int) -> pl.DataFrame:
    """The frames table the messages stand for (data frames only; bus numbered as the file numbers it)."""
    rows = [m for m in messages if not (m.is_error_frame or m.is_remote_frame)]
    return pl.DataFrame(
        {
            "t_ns": [START_NS + round((m.timestamp - START_S) * 1e6) * 1000 for m in rows],
            "bus": [str(m.channel + channel_offset) for m in rows],
            "id": [m.arbitration_id for m in rows],
            "extended": [m.is_extended_id for m in rows],
            "fd": [m.is_fd for m in rows],
            "dlc": [len(m.data) for m in rows],
            "data": [bytes(m.data) for m in rows],
        },
        schema=FRAMES_SCHEMA,
    )


def write(writer_cls, path, messages, **kw):
    writer = writer_cls(str(path), **kw)
    for m in messages:
        writer.on_message_received(m)
    writer.stop()
    return path


def assert_same_frames(got: pl.DataFrame, want: pl.DataFrame) -> None:
    assert got.schema == want.schema
    assert got.height == want.height
    for col in ("bus", "id", "extended", "fd", "dlc", "data"):
        assert got[col].to_list() == want[col].to_list(), col
    err = np.abs(got["t_ns"].to_numpy() - want["t_ns"].to_numpy())
    assert err.max() <= TOL_NS, f"worst timestamp error {err.max()} ns"


def counts(messages):
    return sum(m.is_remote_frame for m in messages), sum(m.is_error_frame for m in messages)


@pytest.mark.parametrize("seed", [1, 2])
def test_asc_written_by_python_can(tmp_path, seed):
    msgs = random_messages(seed)
    with local_tz("UTC"):  # ASCWriter stamps the triggerblock in local time
        path = write(can.ASCWriter, tmp_path / "x.asc", msgs)
    frames, report = read_asc(path)
    assert_same_frames(frames, expected_frames(msgs, channel_offset=1))  # ASC numbers channels from 1
    remote, errors = counts(msgs)
    assert (report.remote, report.error_frames, report.bad) == (remote, errors, 0)
    assert report.records == len(msgs) and report.frames == frames.height


def test_asc_header_time_zone(tmp_path):
    """A Berlin-written ASC read with tz=Europe/Berlin gives true UTC; read as UTC it is 1 h late."""
    msgs = random_messages(3, 30)
    with local_tz("Europe/Berlin"):
        path = write(can.ASCWriter, tmp_path / "berlin.asc", msgs)
    with local_tz("America/New_York"):  # the reading machine's zone must not matter
        berlin, _ = read_asc(path, tz="Europe/Berlin")
        as_utc, _ = read_asc(path, tz="UTC")
    want = expected_frames(msgs, 1)
    assert_same_frames(berlin, want)
    offset = ZoneInfo("Europe/Berlin").utcoffset(datetime.fromtimestamp(START_S, UTC).replace(tzinfo=None))
    assert (as_utc["t_ns"] - berlin["t_ns"]).unique().to_list() == [int(offset.total_seconds() * 1e9)]


def test_asc_date_formats():
    assert parse_asc_date("Nov 14 23:13:20.250 2023") == datetime(2023, 11, 14, 23, 13, 20, 250000)
    assert parse_asc_date("Mär 02 01:02:03.500 pm 2021") == datetime(2021, 3, 2, 13, 2, 3, 500000)
    with pytest.raises(ValueError):
        parse_asc_date("someday")


def test_asc_bad_lines_are_counted_with_line_numbers(tmp_path):
    text = "\n".join(
        [
            "date Tue Nov 14 22:13:20.250 2023",
            "base hex  timestamps absolute",
            "internal events logged",
            "Begin Triggerblock Tue Nov 14 22:13:20.250 2023",
            "   0.000000 Start of measurement",
            "   0.001000 1  123             Rx   d 2 01 02",
            "   0.002000 1  124             Rx   d 2 ZZ 02",  # line 7: not hex
            "   0.003000 2  1FFFFFFFx       Tx   d 1 AA",
            "   0.004000 1  9FF             Rx   d 1 00",  # line 9: 11-bit id out of range
            "   0.005000 1  125             Rx   d 8 01 02",  # line 10: DLC 8, 2 bytes
            "   0.006000 1  ErrorFrame",
            "End TriggerBlock",
        ]
    )
    path = tmp_path / "bad.asc"
    path.write_text(text)
    frames, report = read_asc(path)
    assert frames["id"].to_list() == [0x123, 0x1FFFFFFF]
    assert frames["t_ns"].to_list() == [START_NS + 1_000_000, START_NS + 3_000_000]
    assert report.bad_lines == [7, 9, 10]
    assert report.error_frames == 1
    assert any("ZZ" in e for e in report.bad_examples)


def test_asc_first_frame_right_after_header_is_kept(tmp_path):
    """python-can's header parser swallows the first line after `base`; n2c hands it back."""
    path = tmp_path / "short.asc"
    path.write_text(
        "date Tue Nov 14 22:13:20.250 2023\nbase hex  timestamps absolute\n"
        "   0.001000 1  123             Rx   d 1 07\n   0.002000 1  124             Rx   d 1 08\n"
    )
    frames, report = read_asc(path)
    assert frames["id"].to_list() == [0x123, 0x124]
    assert frames["t_ns"][0] == START_NS + 1_000_000
    assert report.bad == 0


def test_asc_without_date_is_relative(tmp_path):
    path = tmp_path / "rel.asc"
    path.write_text(
        "base hex  timestamps absolute\ninternal events logged\n   1.500000 1  123             Rx   d 1 07\n"
    )
    frames, report = read_asc(path)
    assert frames["t_ns"].to_list() == [1_500_000_000]
    assert any("relative" in n for n in report.notes)


@pytest.mark.parametrize("seed", [4, 5])
def test_blf_written_by_python_can(tmp_path, seed):
    msgs = random_messages(seed)
    path = write(can.BLFWriter, tmp_path / "x.blf", msgs)
    frames, report = read_blf(path)
    assert_same_frames(frames, expected_frames(msgs, channel_offset=1))
    remote, errors = counts(msgs)
    assert (report.remote, report.error_frames, report.bad) == (remote, errors, 0)


def test_blf_truncated_keeps_what_came_before(tmp_path):
    msgs = random_messages(6, 3000, fd=False, specials=False)
    path = write(can.BLFWriter, tmp_path / "x.blf", msgs)
    whole, _ = read_blf(path)
    cut = tmp_path / "cut.blf"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    frames, report = read_blf(cut)
    assert 0 < frames.height < whole.height
    assert frames.equals(whole.head(frames.height))
    assert any("truncated" in n or "announces" in n for n in report.notes)


def test_blf_not_blf_names_the_file(tmp_path):
    path = tmp_path / "fake.blf"
    path.write_bytes(b"this is no binary logging format")
    with pytest.raises(FrameReadError, match="fake.blf"):
        read_blf(path)


@pytest.mark.parametrize("seed", [7, 8])
def test_trc_written_by_python_can(tmp_path, seed):
    msgs = random_messages(seed, fd=False, specials=False)  # TRCWriter writes classic data frames only
    path = write(can.TRCWriter, tmp_path / "x.trc", msgs)
    frames, report = read_trc(path)
    assert_same_frames(frames, expected_frames(msgs, channel_offset=1))  # TRC buses count from 1
    assert report.bad == 0 and report.records == len(msgs)


def test_trc_v21_fd_remote_error_and_bad_lines(tmp_path):
    """A TRC 2.1 file per PEAK's format description, with record types python-can's writer never emits."""
    lines = [
        ";$FILEVERSION=2.1",
        ";$STARTTIME=45244.9259259259",  # days since 1899-12-30
        ";$COLUMNS=N,O,T,B,I,d,R,L,D",
        ";",
        "      1         1.000 DT  1     0123 Rx -  2    01 02",
        "      2         2.000 FD  2 18DAF110 Rx -  9    00 01 02 03 04 05 06 07 08 09 0A 0B",
        "      3         3.000 RR  1     0124 Rx -  4",
        "      4         4.000 ER  1          Rx -  5    00 01 02 03 04",
        "      5         5.000 DT  1     0125 Rx -  2    01 XX",  # line 9: bad hex
        "      6         6.000 FB  1     0126 Tx -  10   " + " ".join(["AB"] * 16),
        "      7         7.000 ST  1 ",
        "      8         8.000 FD  1     0127 Rx -  13   "
        + " ".join(["CD"] * 12),  # line 12: code 13 = 32 bytes
    ]
    path = tmp_path / "v21.trc"
    path.write_text("\n".join(lines) + "\n")
    frames, report = read_trc(path)
    assert frames["id"].to_list() == [0x123, 0x18DAF110, 0x126]
    assert frames["fd"].to_list() == [False, True, True]
    assert frames["dlc"].to_list() == [2, 12, 16]
    assert frames["bus"].to_list() == ["1", "2", "1"]
    start = datetime(1899, 12, 30, tzinfo=UTC).timestamp() + 45244.9259259259 * 86400
    assert abs(frames["t_ns"][0] - round((start + 0.001) * 1e9)) <= TOL_NS
    assert (report.remote, report.error_frames) == (1, 1)
    assert report.bad_lines == [9, 12]


def mf4_available() -> bool:
    try:
        import asammdf  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not mf4_available(), reason="asammdf not installed")
def test_mf4_written_by_python_can(tmp_path):
    msgs = random_messages(9, 150)
    with local_tz("Europe/Berlin"):  # MF4Writer stamps the header with local wall clock, no zone
        path = write(can.MF4Writer, tmp_path / "x.mf4", msgs)
    with local_tz("America/New_York"):  # python-can alone would read this 6 h off; n2c must not
        frames, report = read_mf4(path, tz="Europe/Berlin")
    assert_same_frames(frames, expected_frames(msgs, channel_offset=0))  # MF4 keeps BusChannel as stored
    remote, errors = counts(msgs)
    assert (report.remote, report.error_frames, report.bad) == (remote, errors, 0)


def test_mf4_without_asammdf_says_how_to_install(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "asammdf", None)
    path = tmp_path / "x.mf4"
    path.write_bytes(b"MDF     4.10    ")
    with pytest.raises(FrameReadError, match=r"pip install 'n2c\[mf4\]'"):
        read_mf4(path)


@pytest.mark.skipif(not mf4_available(), reason="asammdf not installed")
@pytest.mark.filterwarnings(
    "ignore::pytest.PytestUnraisableExceptionWarning"
)  # asammdf's __del__ on a failed open
def test_mf4_corrupt_names_the_file(tmp_path):
    path = tmp_path / "broken.mf4"
    path.write_bytes(b"MDF     4.10    " + bytes(200))
    with pytest.raises(FrameReadError, match="broken.mf4"):
        read_mf4(path)


def test_gzipped_input_reads_the_same(tmp_path):
    msgs = random_messages(10, 60)
    path = write(can.BLFWriter, tmp_path / "x.blf", msgs)
    gz = tmp_path / "x.blf.gz"
    gz.write_bytes(gzip.compress(path.read_bytes(), mtime=0))
    plain, _ = read_blf(path)
    packed, _ = read_blf(gz)
    assert packed.equals(plain)


@pytest.mark.skipif(not mf4_available(), reason="asammdf not installed")
def test_mf4_of_decoded_signals_is_refused(tmp_path):
    import asammdf

    mdf = asammdf.MDF(version="4.10")
    mdf.append(asammdf.Signal(np.arange(5.0), np.arange(5.0) * 0.1, name="VehicleSpeed", unit="km/h"))
    path = tmp_path / "signals.mf4"
    mdf.save(path, overwrite=True)
    mdf.close()
    with pytest.raises(FrameReadError, match="signals.mf4.*no CAN bus-logging groups"):
        read_mf4(path)
