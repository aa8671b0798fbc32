"""Vector ASC and BLF, PEAK TRC and ASAM MF4 CAN logs -> frames table, through python-can's readers.

python-can yields one `can.Message` per record; we collect the fields into lists and build the table
once. Conventions, the same for all four formats:

- `bus` is the channel number as the file stores it: Vector (ASC, BLF) and PEAK (TRC) number channels
  from 1, so the tool's "CAN 1" is bus "1" (python-can's 0-based ASC/BLF channel + 1); MF4 keeps its
  `BusChannel` value as written.
- `t_ns`: python-can hands out float64 epoch seconds. ASC offsets are kept as written (python-can is
  told the triggerblock starts at 0) and added to the exact start in integer ns. For BLF, TRC and MF4
  we subtract python-can's start before scaling (t_ns = start_ns + round((ts - start) * 1e9)), so the
  only loss is python-can's own float64 sum, about 0.24 us near 2024; each report states it.
- Header start times that carry no zone (ASC `date`/`Begin Triggerblock`, BLF SYSTEMTIME, TRC
  `$STARTTIME`, MF4 headers flagged "local time") are wall clock in `tz` (default UTC, which is what
  python-can's BLF and TRC writers produce; Vector and PEAK tools write local time: pass their zone).
  A file without any start time gives t_ns relative to the start of measurement, and says so.
- Remote and error frames are counted in the report, not kept. A malformed record is skipped, counted
  and reported with its line (ASC, TRC) or record (BLF, MF4) number.
"""

from __future__ import annotations

import gc
import io
import re
from collections.abc import Callable, Iterable, Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import can
import numpy as np
import polars as pl
from can.io.asc import ASC_MESSAGE_REGEX, ASC_TRIGGER_REGEX
from can.util import dlc2len

from pipeline.frames.common import (
    columns_table,
    fail_if_nothing_parsed,
    finish_frames,
    load_source,
    wall_clock_to_ns,
    wall_ns_to_utc_ns,
    zone,
)
from pipeline.frames.schema import FrameReadError, ParseReport

_MONTHS = {
    "jan": 1, "feb": 2, "mar": 3, "mär": 3, "apr": 4, "may": 5, "mai": 5, "jun": 6, "jul": 7,
    "aug": 8, "sep": 9, "oct": 10, "okt": 10, "nov": 11, "dec": 12, "dez": 12,
}  # fmt: skip
_ASC_DATE_FORMATS = (
    "%m %d %I:%M:%S.%f %p %Y",
    "%m %d %I:%M:%S %p %Y",
    "%m %d %H:%M:%S.%f %Y",
    "%m %d %H:%M:%S %Y",
)
_MONTH_RE = re.compile(r"\b(" + "|".join(_MONTHS) + r")\b", re.IGNORECASE)


# --------------------------------------------------------------------------------------------------
# text input with line numbers (and one line of push-back, for python-can's ASC header parser)


class _NumberedLines:
    """A text file python-can can iterate that knows the 1-based number of the line last handed out."""

    def __init__(self, text: str) -> None:
        lines = text.split("\n")  # only "\n" ends a line (python-can strips the "\r")
        self._lines = iter(lines[:-1] if lines and lines[-1] == "" else lines)
        self._pushed: list[tuple[int, str]] = []
        self.lineno = 0
        self.current = ""

    def __iter__(self) -> _NumberedLines:
        return self

    def __next__(self) -> str:
        if self._pushed:
            self.lineno, self.current = self._pushed.pop()
        else:
            self.current = next(self._lines)
            self.lineno += 1
        return self.current

    def push_back(self) -> None:
        self._pushed.append((self.lineno, self.current))

    def close(self) -> None:
        pass


def parse_asc_date(text: str) -> datetime:
    """The zone-less wall clock of an ASC `date`/`Begin Triggerblock` string ("Nov 14 23:13:20.250 2023")."""
    numeric = _MONTH_RE.sub(lambda m: f"{_MONTHS[m.group(1).lower()]:02d}", text.strip())
    for fmt in _ASC_DATE_FORMATS:
        try:
            return datetime.strptime(numeric, fmt)
        except ValueError:
            continue
    raise ValueError(f"unrecognised ASC date {text!r}")


class _ASCReader(can.ASCReader):
    """python-can's ASC reader with zone-aware header times and malformed lines counted, not fatal."""

    def __init__(self, lines: _NumberedLines, tz: Any, problems: list[tuple[int, str]]) -> None:
        super().__init__(lines, relative_timestamp=False)
        self._lines = lines
        self._tz = tz
        self._problems = problems
        self.block_start_ns: int | None = None  # exact start of the current triggerblock (or date header)
        self.absolute = False
        self.unparsed_dates: list[str] = []

    def _datetime_to_timestamp(self, datetime_string: str) -> float:  # type: ignore[override]
        try:
            wall = parse_asc_date(datetime_string)
        except ValueError:
            self.unparsed_dates.append(datetime_string)
            self.block_start_ns = None
            return 0.0
        self.block_start_ns = wall_clock_to_ns(wall, self._tz)
        self.absolute = True
        return 0.0  # python-can adds this to every offset: keep its floats small and exact

    def _extract_header(self) -> None:
        super()._extract_header()
        # python-can stops at the first non-header line and drops it; give it back if it is an event
        line = self._lines.current.strip()
        if ASC_MESSAGE_REGEX.match(line) or ASC_TRIGGER_REGEX.match(line):
            self._lines.push_back()

    def _process_classic_can_frame(self, line: str, msg_kwargs: dict[str, Any]) -> can.Message | None:
        try:
            return super()._process_classic_can_frame(line, msg_kwargs)
        except (ValueError, IndexError) as exc:
            self._problems.append((self._lines.lineno, f"{exc}: {self._lines.current.strip()}"))
            return None

    def _process_fd_can_frame(self, line: str, msg_kwargs: dict[str, Any]) -> can.Message | None:
        try:
            return super()._process_fd_can_frame(line, msg_kwargs)
        except (ValueError, IndexError) as exc:
            self._problems.append((self._lines.lineno, f"{exc}: {self._lines.current.strip()}"))
            return None


class _TRCReader(can.TRCReader):
    """python-can's TRC reader with malformed lines counted (python-can logs and drops them)."""

    def __init__(self, lines: _NumberedLines, problems: list[tuple[int, str]]) -> None:
        super().__init__(lines)
        self._lines = lines
        self._problems = problems
        self.error_lines = 0
        self.other_lines = 0

    def _record_type(self, cols: tuple[str, ...]) -> str:
        if "T" in self.columns:
            return cols[self.columns["T"]]
        return cols[3] if self.file_version.value == 103 else cols[2]

    def _parse_line(self, line: str) -> can.Message | None:
        try:
            cols = tuple(line.split(maxsplit=self._num_columns))
            msg = self._parse_cols(cols)
            if msg is None:
                kind = self._record_type(cols) if len(cols) > 3 else ""
                if kind in ("ER", "Error"):
                    self.error_lines += 1
                else:
                    self.other_lines += 1
            return msg
        except (IndexError, ValueError, KeyError) as exc:
            self._problems.append((self._lines.lineno, f"{exc or type(exc).__name__}: {line.strip()}"))
            return None


# --------------------------------------------------------------------------------------------------
# shared: messages -> table

Problems = list[tuple[int, str]]


def _guarded(messages: Iterable[can.Message], on_error: Callable[[Exception], None]) -> Iterator[can.Message]:
    """Iterate python-can messages; a reader that raises mid-file stops there and says so via on_error."""
    it = iter(messages)
    while True:
        try:
            msg = next(it)
        except StopIteration:
            return
        except Exception as exc:  # noqa: BLE001 - python-can raises struct.error, BLFParseError, zlib.error, ...
            on_error(exc)
            return
        yield msg


def _stop_here(
    report: ParseReport, problems: Problems, what: str, where: Callable[[], int] | None = None
) -> Callable[[Exception], None]:
    """An on_error that records the unreadable record (at `where()`, else the next record number) and
    notes that the rest of the file was lost."""

    def on_error(exc: Exception) -> None:
        n = where() if where is not None else report.records + len(problems) + 1
        problems.append((n, f"unreadable, reading stopped here ({type(exc).__name__}: {exc})"))
        report.notes.append(f"file truncated or corrupt at {what} {n}: the rest of it could not be read")

    return on_error


def _from_start(base_s: float, base_ns: int) -> Callable[[np.ndarray], np.ndarray]:
    """Float seconds -> int64 ns, subtracting the start first so float64 loses as little as possible."""
    return lambda t: np.round((t - base_s) * 1e9).astype(np.int64) + np.int64(base_ns)


def _messages_to_table(
    messages: Iterable[can.Message],
    report: ParseReport,
    *,
    channel_offset: int,
    position: Callable[[int], int],
    to_ns: Callable[[np.ndarray], np.ndarray],
    fd_dlc_is_code: bool = False,
) -> pl.DataFrame:
    """Collect python-can messages into a frames table (plus `_pos`, `_raw`), counting remote/error.

    python-can's `dlc` is the classic DLC code (9..15 mean 8 bytes) and, for FD, the byte length,
    except the TRC reader, which leaves FD frames with the DLC code (`fd_dlc_is_code`).
    """
    ts: list[float] = []
    bus: list[str] = []
    ids: list[int] = []
    ext: list[bool] = []
    fd: list[bool] = []
    dlc: list[int] = []
    data: list[bytes] = []
    pos: list[int] = []
    for i, msg in enumerate(messages):
        report.records += 1
        if msg.is_error_frame:
            report.error_frames += 1
            continue
        if msg.is_remote_frame:
            report.remote += 1
            continue
        ch = msg.channel
        ts.append(msg.timestamp)
        bus.append(
            str(ch + channel_offset) if isinstance(ch, int) else ("unknown" if ch is None else str(ch))
        )
        ids.append(msg.arbitration_id)
        ext.append(bool(msg.is_extended_id))
        fd.append(bool(msg.is_fd))
        if msg.is_fd:
            dlc.append(dlc2len(msg.dlc) if fd_dlc_is_code and msg.dlc <= 15 else msg.dlc)
        else:
            dlc.append(min(msg.dlc, 8))
        data.append(bytes(msg.data))
        pos.append(position(i))
    t = np.asarray(ts, dtype=np.float64)
    if t.size:
        res_ns = float(np.spacing(np.abs(t).max())) * 1e9
        report.notes.append(
            "timestamps come from python-can as float64 seconds: "
            f"t_ns exact to about {max(res_ns, 1.0):.0f} ns"
        )
    columns = {"t_ns": to_ns(t), "bus": bus, "id": ids, "extended": ext, "fd": fd, "dlc": dlc, "data": data}
    return columns_table(columns, pos)


def _finish(
    table: pl.DataFrame, report: ParseReport, problems: Problems, label: str, what: str, fmt: str
) -> tuple[pl.DataFrame, ParseReport]:
    if problems:
        report.records += len(problems)
        report.add_bad([n for n, _ in problems], [f"{what} {n}: {text}" for n, text in problems[:8]])
    frames = finish_frames(table, report, what=what)
    report.frames = frames.height
    fail_if_nothing_parsed(report, label, fmt)
    return frames, report


def _text_messages(
    reader: can.io.generic.TextIOMessageReader,
    lines: _NumberedLines,
    report: ParseReport,
    problems: Problems,
    positions: list[int],
    header_errors: list[Exception],
) -> Iterator[can.Message]:
    """Messages of a text-format reader, remembering each one's line number."""

    def on_error(exc: Exception) -> None:
        if report.records == 0 and not problems:
            header_errors.append(exc)  # python-can failed on the header: the file is not this format
        else:
            _stop_here(report, problems, "line", lambda: lines.lineno)(exc)

    for msg in _guarded(reader, on_error):
        positions.append(lines.lineno)
        yield msg


def _open_binary(factory: Callable[[io.BytesIO], Any], raw_bytes: bytes, label: str, magic: bytes, kind: str):
    """A python-can binary-format reader over the bytes, or a FrameReadError naming the file."""
    if not raw_bytes.startswith(magic):
        raise FrameReadError(f"{label}: not a {kind} at the start")
    try:
        return factory(io.BytesIO(raw_bytes))
    except Exception as exc:  # noqa: BLE001 - struct.error, BLFParseError, asammdf's many error types
        failure = f"{type(exc).__name__}: {exc}"
    # asammdf's half-built MDF4 objects raise in __del__: let them go now, not inside unrelated code
    gc.collect()
    raise FrameReadError(f"{label}: unreadable {kind.split(' (')[0]} ({failure})")


# --------------------------------------------------------------------------------------------------
# the four readers

_ASC_HEADER = re.compile(rb"^\s*(date|base)\s", re.IGNORECASE | re.MULTILINE)


def read_asc(
    source: str | Path | bytes, *, tz: str = "UTC", name: str | None = None
) -> tuple[pl.DataFrame, ParseReport]:
    """Read a Vector ASC log; header times are wall clock in `tz`; bus is the ASC channel number (1-based)."""
    raw_bytes, report = load_source(source, name)
    label = report.source
    zi = zone(tz, label)
    if not _ASC_HEADER.search(raw_bytes[:4096]):
        head = raw_bytes.lstrip()[:60].decode("latin-1")
        raise FrameReadError(f"{label}: not a Vector ASC log (no 'date'/'base' header line; starts {head!r})")
    lines = _NumberedLines(raw_bytes.decode("utf-8", errors="replace"))
    problems: Problems = []
    reader = _ASCReader(lines, zi, problems)
    positions: list[int] = []
    header_errors: list[Exception] = []
    starts: list[int] = []  # exact start (ns) of the triggerblock each data frame belongs to

    def with_start(messages: Iterator[can.Message]) -> Iterator[can.Message]:
        for msg in messages:
            if not (msg.is_error_frame or msg.is_remote_frame):
                starts.append(reader.block_start_ns or 0)
            yield msg

    def to_ns(t: np.ndarray) -> np.ndarray:  # offsets in the file + the start of their triggerblock
        return np.round(t * 1e9).astype(np.int64) + np.array(starts, dtype=np.int64)

    try:
        messages = with_start(_text_messages(reader, lines, report, problems, positions, header_errors))
        table = _messages_to_table(
            messages, report, channel_offset=1, position=lambda i: positions[i], to_ns=to_ns
        )
    finally:
        reader.stop()
    if header_errors:
        raise FrameReadError(f"{label}: unreadable ASC header ({header_errors[0]})")
    if not reader.absolute:
        detail = f" (unparsable: {reader.unparsed_dates[0]!r})" if reader.unparsed_dates else ""
        report.notes.append(
            f"no absolute start time in the ASC header{detail}: t_ns is relative to measurement start"
        )
    else:
        report.notes.append(f"ASC header times read as wall clock in {tz}")
    if (reader.timestamps_format or "").lower() == "relative":
        report.notes.append(
            "ASC header says 'timestamps relative' (each relative to the previous event); python-can and n2c "
            "read every timestamp as an offset from measurement start, so times in this file are not absolute"
        )
    ignored = lines.lineno - report.records - len(problems)
    if ignored > 0:
        report.notes.append(
            f"{ignored} ASC lines are not CAN frames (header, comments, events, statistics): ignored"
        )
    return _finish(table, report, problems, label, "line", "ASC")


def read_blf(
    source: str | Path | bytes, *, tz: str = "UTC", name: str | None = None
) -> tuple[pl.DataFrame, ParseReport]:
    """Read a Vector BLF log; header SYSTEMTIME is wall clock in `tz`; bus is the BLF channel (1-based)."""
    raw_bytes, report = load_source(source, name)
    label = report.source
    zi = zone(tz, label)
    reader = _open_binary(can.BLFReader, raw_bytes, label, b"LOGG", "BLF file (no 'LOGG' signature)")
    problems: Problems = []
    start_s = float(reader.start_timestamp or 0.0)  # python-can reads SYSTEMTIME (ms) as UTC
    start_ns = wall_ns_to_utc_ns(round(start_s * 1e3) * 1_000_000, zi) if start_s else 0
    try:
        table = _messages_to_table(
            _guarded(reader, _stop_here(report, problems, "object")),
            report,
            channel_offset=1,
            position=lambda i: i + 1,
            to_ns=_from_start(start_s, start_ns),
        )
    finally:
        reader.stop()
    if start_s:
        report.notes.append(f"BLF header start time read as wall clock in {tz}")
    else:
        report.notes.append("BLF header has no start time: t_ns is relative to measurement start")
    if reader.object_count and reader.object_count > report.records + len(problems):
        report.notes.append(
            f"BLF header announces {reader.object_count} objects, {report.records} were CAN frames: the rest "
            "are objects python-can does not read (texts, markers, other buses) or were lost to truncation"
        )
    return _finish(table, report, problems, label, "object", "BLF")


def read_trc(
    source: str | Path | bytes, *, tz: str = "UTC", name: str | None = None
) -> tuple[pl.DataFrame, ParseReport]:
    """Read a PEAK TRC trace (versions 1.0, 1.1, 1.3, 2.0, 2.1); `$STARTTIME` is wall clock in `tz`."""
    raw_bytes, report = load_source(source, name)
    label = report.source
    zi = zone(tz, label)
    lines = _NumberedLines(raw_bytes.decode("utf-8", errors="replace"))
    problems: Problems = []
    reader = _TRCReader(lines, problems)
    positions: list[int] = []
    header_errors: list[Exception] = []

    def to_ns(t: np.ndarray) -> np.ndarray:  # evaluated after reading, once the header is parsed
        start = reader.start_time  # python-can reads $STARTTIME as UTC
        if start is None:
            return _from_start(0.0, 0)(t)
        start_s = start.timestamp()
        return _from_start(start_s, wall_ns_to_utc_ns(round(start_s * 1e6) * 1000, zi))(t)

    try:
        messages = _text_messages(reader, lines, report, problems, positions, header_errors)
        table = _messages_to_table(
            messages,
            report,
            channel_offset=0,
            position=lambda i: positions[i],
            to_ns=to_ns,
            fd_dlc_is_code=True,
        )
    finally:
        reader.stop()
    if header_errors:
        exc = header_errors[0]
        raise FrameReadError(f"{label}: unsupported or unreadable TRC header ({type(exc).__name__}: {exc})")
    if reader.start_time is None:
        report.notes.append("TRC file has no $STARTTIME: t_ns is relative to the start of the trace")
    else:
        report.notes.append(f"TRC $STARTTIME read as wall clock in {tz}")
    if reader.error_lines:
        report.error_frames += reader.error_lines
        report.records += reader.error_lines
    if reader.other_lines:
        report.notes.append(
            f"{reader.other_lines} TRC records of other types (status, events, bus info): ignored"
        )
    return _finish(table, report, problems, label, "line", "TRC")


def read_mf4(
    source: str | Path | bytes, *, tz: str = "UTC", name: str | None = None
) -> tuple[pl.DataFrame, ParseReport]:
    """Read an ASAM MDF4 CAN bus log (CAN_DataFrame groups); needs asammdf: `pip install 'n2c[mf4]'`."""
    raw_bytes, report = load_source(source, name)
    label = report.source
    zi = zone(tz, label)
    try:
        import asammdf  # noqa: F401
    except ImportError:
        raise FrameReadError(
            f"{label}: reading MF4 needs the asammdf package: pip install 'n2c[mf4]'"
        ) from None
    from pipeline.core.startup import mf4_module

    reader = _open_binary(
        mf4_module().MF4Reader, raw_bytes, label, b"MDF ", "MDF file (no 'MDF' identification block)"
    )
    problems: Problems = []
    try:
        header = reader._mdf.header  # python-can keeps the asammdf handle private; we need its time flags
        pycan_start = header.start_time.timestamp()  # what python-can added to every timestamp
        if not hasattr(header, "time_flags"):
            raise FrameReadError(f"{label}: an MDF 3 file; only MDF 4 bus logging (.mf4) holds CAN frames")
        if header.time_flags & 1:  # MDF4 "local time" flag: abs_time is wall clock without a zone
            start_ns = wall_ns_to_utc_ns(int(header.abs_time), zi)
            report.notes.append(f"MF4 header start time is wall clock without a zone: read in {tz}")
        else:
            start_ns = int(header.abs_time)
        names = {str(ch.name) for group in reader._mdf.groups for ch in group.channels}
        if not names & {"CAN_DataFrame", "CAN_ErrorFrame", "CAN_RemoteFrame"}:
            raise FrameReadError(
                f"{label}: no CAN bus-logging groups (CAN_DataFrame) in this MDF file; "
                "an MDF of decoded signals holds no raw frames to read"
            )
        table = _messages_to_table(
            _guarded(reader, _stop_here(report, problems, "record")),
            report,
            channel_offset=0,
            position=lambda i: i + 1,
            to_ns=_from_start(pycan_start, start_ns),
        )
    finally:
        reader.stop()
    return _finish(table, report, problems, label, "record", "MF4")


READERS: dict[str, Callable[..., tuple[pl.DataFrame, ParseReport]]] = {
    "asc": read_asc,
    "blf": read_blf,
    "trc": read_trc,
    "mf4": read_mf4,
}
