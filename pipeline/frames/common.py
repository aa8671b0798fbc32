"""What every CAN-log reader of `pipeline.frames` shares (the readers import it; it imports no reader).

- **Input**: `open_input` opens a path or wraps bytes and gunzips on the fly when the content starts with
  the gzip magic (whatever the file is called); `load_source` reads a whole input that way and starts
  its `ParseReport`; `read_head` gives the first bytes, for format sniffing.
- **Times**: IANA zones (`zone`) and exact wall-clock -> UTC epoch nanoseconds conversions.
- **The frames contract**: `finish_frames` moves rows that break it into the report and sorts by time,
  `sort_by_time`, `columns_table` (per-record lists -> table), `fail_if_nothing_parsed`.

Damaged gzip input, one policy for every format: a truncated or corrupt gzip stream is not an error. The
bytes before the damage are read (a recording cut off by a power loss or a full disk is common, and a user
would rather keep the drive than lose all of it), and the input's ParseReport carries the note
``gzip stream is truncated: everything before that point was read`` (or ``... is corrupt near compressed
byte N (...)``), which `n2c decode` and the quality report show. What the shortened content then holds
(a cut last line, a BLF object or MCAP chunk) is judged by the format's reader, as for an uncompressed
file cut at the same place.
"""

from __future__ import annotations

import contextlib
import io
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import BinaryIO
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from pipeline.core.startup import lazy_import
from pipeline.frames.schema import FrameReadError, ParseReport, conform, frames_schema

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

Source = str | Path | bytes | bytearray | memoryview

GZIP_MAGIC = b"\x1f\x8b"
_GZIP_BLOCK = 1 << 20  # compressed bytes read per step
_GZIP_PIECE = 1 << 16  # ... and fed to zlib at a time: a corruption loses at most this much before it
_VALID_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


# --------------------------------------------------------------------------------------------- input


@dataclass
class InputState:
    """Where the bytes come from and what happened while reading them."""

    label: str
    gzip_problem: str | None = None
    total_bytes: int = 0

    def gzip_note(self) -> str | None:
        """The report note for a damaged gzip stream (None when there was no damage).

        Raises FrameReadError when the damage came before the first byte of data: there is nothing to keep.
        """
        if not self.gzip_problem:
            return None
        if self.total_bytes == 0:
            raise FrameReadError(f"{self.label}: gzip stream is {self.gzip_problem} before its first "
                                 "byte of data")
        return f"gzip stream is {self.gzip_problem}: everything before that point was read"


class Gunzip(io.RawIOBase):
    """Streaming gzip decoder that keeps every byte before a truncation or corruption (and says so).

    A recording cut off by a power loss is common; gzip.GzipFile would raise and lose the last block.
    Multi-member streams (``cat a.gz b.gz``) are read through. `block` compressed bytes are read per
    step, and fed to zlib in pieces of 64 KiB (what a corruption loses at most, with what follows it).
    """

    def __init__(self, raw: BinaryIO, state: InputState, block: int = _GZIP_BLOCK):
        self._raw = raw
        self._state = state
        self._block = block
        self._dec = zlib.decompressobj(16 + zlib.MAX_WBITS)
        self._pending = memoryview(b"")
        self._done = False
        self._consumed = 0

    def readable(self) -> bool:
        return True

    def _refill(self) -> None:
        comp = self._raw.read(self._block)
        if not comp:
            if not self._dec.eof:
                self._state.gzip_problem = "truncated"
            self._done = True
            return
        out = []
        view = memoryview(comp)
        fed = self._consumed  # stream offset of the bytes given to zlib last
        try:
            for at in range(0, len(comp), _GZIP_PIECE):
                piece = view[at : at + _GZIP_PIECE]
                fed = self._consumed + at
                while piece:
                    if self._dec.eof:  # the next member of a multi-member stream
                        self._dec = zlib.decompressobj(16 + zlib.MAX_WBITS)
                    out.append(self._dec.decompress(piece))
                    rest = self._dec.unused_data if self._dec.eof else b""
                    fed += len(piece) - len(rest)
                    piece = rest
        except zlib.error as exc:
            self._state.gzip_problem = f"corrupt near compressed byte {fed} ({exc})"
            self._done = True
        self._consumed += len(comp)
        self._pending = memoryview(b"".join(out))

    def readinto(self, b) -> int:  # type: ignore[override]
        while not len(self._pending) and not self._done:
            self._refill()
        n = min(len(b), len(self._pending))
        b[:n] = self._pending[:n]
        self._pending = self._pending[n:]
        return n

    def readall(self) -> bytes:
        parts = []
        while True:
            if len(self._pending):
                parts.append(self._pending)
                self._pending = memoryview(b"")
            if self._done:
                return b"".join(parts)
            self._refill()


@contextlib.contextmanager
def open_input(source: Source, name: str | None = None, *, block: int = _GZIP_BLOCK
               ) -> Iterator[tuple[BinaryIO, InputState]]:
    """Open a path (plain or gzip, told apart by the magic bytes) or wrap bytes; yield (file, state).

    `name` labels the input in messages (default: the path, or "<bytes>"). A damaged gzip stream ends
    the file early and sets `state.gzip_problem` (see the module docstring).
    """
    with contextlib.ExitStack() as stack:
        if isinstance(source, bytes | bytearray | memoryview):
            state = InputState(name or "<bytes>")
            raw: BinaryIO = io.BytesIO(source)
        elif isinstance(source, str | Path):
            path = Path(source)
            state = InputState(name or str(path))
            if path.is_dir():
                raise FrameReadError(f"{state.label}: is a directory, expected a CAN log file")
            if not path.is_file():
                raise FrameReadError(f"{state.label}: no such file")
            raw = stack.enter_context(open(path, "rb"))
        else:
            raise TypeError(f"source must be a path or bytes, not {type(source).__name__}")
        magic = raw.read(2)
        raw.seek(0)
        if magic == GZIP_MAGIC:
            raw = Gunzip(raw, state, block)  # type: ignore[assignment]
        yield raw, state


def load_source(source: Source, name: str | None = None) -> tuple[bytes, ParseReport]:
    """The bytes of a file or in-memory input, gunzipped when gzip-compressed, and the input's new report.

    The report is named after the input (`name`, else the path or "<bytes>") and holds the note of a
    damaged gzip stream, whose intact part is what is returned (FrameReadError if it has none).
    """
    with open_input(source, name) as (fobj, state):
        data = fobj.read()
    state.total_bytes = len(data)
    report = ParseReport(source=state.label)
    if note := state.gzip_note():
        report.notes.append(note)
    return data, report


def read_head(source: Source, limit: int, name: str | None = None) -> bytes:
    """The first `limit` bytes of an input (gunzipped when gzip-compressed; a damaged stream gives its
    intact part, FrameReadError if it has none), for telling formats apart."""
    parts: list[bytes] = []
    n = 0
    with open_input(source, name, block=min(limit, _GZIP_BLOCK)) as (fobj, state):
        while n < limit:
            got = fobj.read(limit - n)
            if not got:
                break
            parts.append(got)
            n += len(got)
    state.total_bytes = n
    state.gzip_note()  # raises if the stream was damaged before its first byte
    return b"".join(parts)


# --------------------------------------------------------------------------------------------- times


def zone(tz: str, label: str) -> ZoneInfo:
    """The IANA time zone `tz`, or a FrameReadError naming the input that asked for it."""
    try:
        return ZoneInfo(tz)
    except (ZoneInfoNotFoundError, ValueError):
        raise FrameReadError(
            f"{label}: unknown time zone {tz!r} (expected an IANA name like 'UTC')"
        ) from None


def wall_clock_to_ns(wall: datetime, tz: ZoneInfo) -> int:
    """Exact UTC epoch nanoseconds of a zone-less wall-clock time that was read in zone `tz`."""
    delta = wall.replace(tzinfo=tz) - _EPOCH
    return (delta.days * 86_400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1_000


def wall_ns_to_utc_ns(wall_ns: int, tz: ZoneInfo) -> int:
    """UTC epoch ns of a zone-less wall-clock time as ns since 1970-01-01 00:00 on that clock, in `tz`."""
    wall = datetime(1970, 1, 1) + timedelta(microseconds=wall_ns // 1000)
    offset = tz.utcoffset(wall) or timedelta(0)
    return wall_ns - (offset.days * 86_400 + offset.seconds) * 1_000_000_000 - offset.microseconds * 1_000


# ------------------------------------------------------------------------------- the frames contract


def finish_frames(table: pl.DataFrame, report: ParseReport, *, what: str = "record") -> pl.DataFrame:
    """Check a reader's rows against the frames contract, move violators to the report, sort by time.

    `table` carries the frames columns plus `_pos` (line or record number, for the report) and `_raw`
    (the offending input, for the examples), optionally `_reason` (a reader's own diagnosis, null where
    the row is fine). `dlc` holds the byte count the record claims; a data
    payload shorter than that, an id outside its 11/29-bit range, a classic payload over 8 bytes or an
    FD length CAN FD cannot carry makes the record bad.
    """
    n_data = pl.col("data").bin.size()
    reason = (
        pl.when(pl.col("t_ns").is_null())
        .then(pl.lit("no timestamp"))
        .when(pl.col("id").is_null() | pl.col("data").is_null() | pl.col("dlc").is_null())
        .then(pl.lit("unreadable id or data"))
        .when(pl.col("id") > 0x1FFFFFFF)
        .then(pl.lit("id exceeds 29 bits"))
        .when(~pl.col("extended") & (pl.col("id") > 0x7FF))
        .then(pl.lit("standard id exceeds 11 bits"))
        .when(n_data < pl.col("dlc"))
        .then(pl.lit("fewer data bytes than the length field says"))
        .when(~pl.col("fd") & (n_data > 8))
        .then(pl.lit("classic CAN frame with more than 8 data bytes"))
        .when(pl.col("fd") & ~n_data.is_in(list(_VALID_FD_LENGTHS)))
        .then(pl.lit("not a CAN FD payload length"))
        .otherwise(None)
    )
    if "_reason" in table.columns:  # a reader's own, more specific diagnosis comes first
        reason = pl.coalesce(pl.col("_reason"), reason)
    table = table.with_columns(reason.alias("_reason"))
    bad = table.filter(pl.col("_reason").is_not_null())
    if bad.height:
        shown = bad.head(8).with_columns(pl.coalesce(pl.col("_raw"), _described()).alias("_raw"))
        examples = [
            f"{what} {pos}: {why}: {raw}"
            for pos, why, raw in shown.select("_pos", "_reason", "_raw").iter_rows()
        ]
        report.add_bad(bad["_pos"].cast(pl.Int64).to_list(), examples)
    good = table.filter(pl.col("_reason").is_null()).with_columns(pl.col("data").bin.size().alias("dlc"))
    out = conform(good)
    return sort_by_time(out, report)


def _described() -> pl.Expr:
    """A readable stand-in for a record a reader kept no raw text of: its fields."""
    return pl.format(
        "t_ns={} bus={} id=0x{} extended={} fd={} length={} data={}",
        pl.col("t_ns"),
        pl.col("bus"),
        pl.col("id").cast(pl.Int64).map_elements(lambda v: f"{v:X}", return_dtype=pl.String),
        pl.col("extended"),
        pl.col("fd"),
        pl.col("dlc"),
        pl.col("data").bin.encode("hex"),
    )


def sort_by_time(frames: pl.DataFrame, report: ParseReport) -> pl.DataFrame:
    """Stable-sort a frames table by `t_ns` if it is not already, saying so in the report."""
    if frames.height < 2 or frames["t_ns"].is_sorted():
        return frames
    behind = int((frames["t_ns"].diff() < 0).sum())
    report.notes.append(
        f"{behind} frames arrived earlier in time than the frame before them; table stable-sorted by t_ns"
    )
    return frames.sort("t_ns", maintain_order=True)


def fail_if_nothing_parsed(report: ParseReport, label: str, what: str) -> None:
    """Raise FrameReadError when an input had records but not one of them could be read."""
    if report.frames == 0 and report.bad > 0 and report.remote == 0 and report.error_frames == 0:
        first = report.bad_examples[0] if report.bad_examples else "?"
        raise FrameReadError(
            f"{label}: none of its {report.bad} {what} records could be read; first problem: {first}"
        )


def columns_table(
    columns: dict[str, Sequence], positions: Sequence[int], raws: Sequence[str] | None = None
) -> pl.DataFrame:
    """A frames-shaped table (plus `_pos`, `_raw`) from per-record python lists, built in one go.

    Without `raws` the report describes a bad record by its fields."""
    data = {
        name: pl.Series(name, columns[name], dtype=dtype, strict=False)
        for name, dtype in frames_schema().items()
        if name != "dlc"
    }
    data["dlc"] = pl.Series("dlc", columns["dlc"], dtype=pl.Int32, strict=False)
    data["_pos"] = pl.Series("_pos", positions, dtype=pl.Int64)
    data["_raw"] = pl.Series("_raw", raws if raws is not None else [None] * len(positions), dtype=pl.String)
    return pl.DataFrame(data)
