"""One entry point for every CAN log n2c reads: detect the format, call its reader, return one frames table.

`read_frames(path)` picks the reader from the extension (sniffing content where an extension is shared:
`.log`/`.txt` between candump flavours, `.csv` for GVRET), reads `.gz`-compressed copies of any format
transparently, and hands back the canonical frames table (see `schema.py`) sorted by `t_ns`, plus the
`ParseReport` that accounts for every record it skipped.

The module also holds the small pieces the readers share: loading a path or bytes (gunzipping on the
fly), checking reader output against the frames contract, and the "nothing parsed" error.
"""

from __future__ import annotations

import gzip
import zlib
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from pipeline._startup import lazy_import
from pipeline.frames.schema import (
    FrameReadError,
    ParseReport,
    conform,
    frames_schema,
)

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

FORMATS: tuple[str, ...] = (
    "auto",
    "candump",
    "candump-console",
    "asc",
    "blf",
    "trc",
    "mf4",
    "gvret",
    "mcap",
)

# extension (after stripping .gz) -> format; None means "sniff the content"
_BY_EXTENSION: dict[str, str | None] = {
    ".log": None,
    ".candump": None,
    ".txt": None,
    ".asc": "asc",
    ".blf": "blf",
    ".trc": "trc",
    ".mf4": "mf4",
    ".mdf": "mf4",
    ".csv": None,
    ".mcap": "mcap",
}

_GZIP_MAGIC = b"\x1f\x8b"
_SNIFF_BYTES = 64 * 1024
_VALID_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


# --------------------------------------------------------------------------------------------------
# shared helpers for the readers


def load_source(source: str | Path | bytes, name: str | None = None) -> tuple[bytes, str]:
    """The bytes of a file or in-memory input, gunzipped when gzip-compressed, and a name for messages."""
    if isinstance(source, bytes | bytearray | memoryview):
        data = bytes(source)
        label = name or "<bytes>"
    else:
        path = Path(source)
        label = name or str(path)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise FrameReadError(f"{label}: no such file") from None
        except IsADirectoryError:
            raise FrameReadError(f"{label}: is a directory, expected a CAN log file") from None
    if data[:2] == _GZIP_MAGIC:
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError, zlib.error) as exc:
            raise FrameReadError(f"{label}: corrupt gzip stream ({exc})") from None
    return data, label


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
    """UTC epoch ns of a zone-less wall-clock time given as ns since 1970-01-01 00:00 on that clock, in `tz`."""
    wall = datetime(1970, 1, 1) + timedelta(microseconds=wall_ns // 1000)
    offset = tz.utcoffset(wall) or timedelta(0)
    return wall_ns - (offset.days * 86_400 + offset.seconds) * 1_000_000_000 - offset.microseconds * 1_000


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


# --------------------------------------------------------------------------------------------------
# format detection


def _strip_gz(path: Path) -> tuple[str, bool]:
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        return (suffixes[-2] if len(suffixes) > 1 else ""), True
    return (suffixes[-1] if suffixes else ""), False


def _head(path: Path, gz: bool) -> bytes:
    try:
        if gz:
            with gzip.open(path, "rb") as fh:
                return fh.read(_SNIFF_BYTES)
        with path.open("rb") as fh:
            return fh.read(_SNIFF_BYTES)
    except FileNotFoundError:
        raise FrameReadError(f"{path}: no such file") from None
    except (OSError, EOFError, zlib.error) as exc:
        raise FrameReadError(f"{path}: cannot read ({exc})") from None


def _sniff_text(head: bytes) -> str | None:
    from pipeline.frames.gvret import sniff_gvret

    if sniff_gvret(head):
        return "gvret"
    try:
        from pipeline.frames.candump import sniff_candump
    except ImportError:
        return None
    return sniff_candump(head)


def _sniff_magic(head: bytes) -> str | None:
    if head.startswith(b"LOGG"):
        return "blf"
    if head.startswith(b"\x89MCAP"):
        return "mcap"
    if head.startswith(b"MDF     "):
        return "mf4"
    if head.lstrip().startswith(b";$FILEVERSION"):
        return "trc"
    text = head[:4096].decode("latin-1").lower()
    if text.startswith("date ") and "base " in text:
        return "asc"
    return None


def detect_format(path: str | Path) -> str:
    """The format name of a CAN log, from its extension and, where that is ambiguous, its first bytes."""
    path = Path(path)
    ext, gz = _strip_gz(path)
    accepted = ", ".join(f for f in FORMATS if f != "auto")
    if ext in _BY_EXTENSION and _BY_EXTENSION[ext] is not None:
        return _BY_EXTENSION[ext]  # type: ignore[return-value]
    head = _head(path, gz)
    found = _sniff_text(head) if ext in _BY_EXTENSION else (_sniff_magic(head) or _sniff_text(head))
    if found is None:
        if ext == ".csv":
            why = "a .csv file without the GVRET/SavvyCAN header 'Time Stamp,ID,Extended,...'"
        elif ext in _BY_EXTENSION:
            why = f"a {ext} file that is neither a candump -L log nor candump console output"
        else:
            why = f"unknown extension {ext or '(none)'!r} and no recognisable content"
        raise FrameReadError(
            f"{path}: cannot tell the CAN log format ({why}). Accepted formats: {accepted} "
            f"(extensions .log .candump .txt .asc .blf .trc .mf4 .mdf .csv .mcap, each optionally .gz); "
            f"force one with --format (CLI) or format= (API)"
        )
    return found


# --------------------------------------------------------------------------------------------------
# the dispatcher


def read_frames(
    path: str | Path,
    *,
    format: str = "auto",
    period_s: float | None = None,
    tz: str = "UTC",
    mcap_topics: list[str] | None = None,
) -> tuple[pl.DataFrame, ParseReport]:
    """Read any supported CAN log into the canonical frames table (sorted by t_ns) and its parse report.

    `period_s` is the frame period used for candump console output that has no timestamps; `tz` is the
    zone of wall-clock times stored without one (candump console `-ta`, ASC/BLF/TRC/MF4 header start
    times); `mcap_topics` restricts MCAP reading to those topics.
    """
    if format not in FORMATS:
        raise FrameReadError(f"{path}: unknown format {format!r}; accepted: {', '.join(FORMATS)}")
    path = Path(path)
    fmt = detect_format(path) if format == "auto" else format
    label = str(path)
    if fmt == "candump":
        from pipeline.frames.candump import read_candump_log

        frames, report = read_candump_log(path, name=label)
    elif fmt == "candump-console":
        from pipeline.frames.candump import read_candump_console

        frames, report = read_candump_console(path, period_s=period_s, tz=tz, name=label)
    elif fmt in ("asc", "blf", "trc", "mf4"):
        from pipeline.frames import pycan_formats

        frames, report = pycan_formats.READERS[fmt](path, tz=tz, name=label)
    elif fmt == "gvret":
        from pipeline.frames.gvret import read_gvret

        frames, report = read_gvret(path, name=label)
    else:
        from pipeline.frames.mcap_frames import read_mcap_frames

        frames, report = read_mcap_frames(path, topics=mcap_topics, name=label)
    frames = sort_by_time(conform(frames), report)
    if format == "auto":
        report.notes.insert(0, f"format detected: {fmt}")
    return frames, report
