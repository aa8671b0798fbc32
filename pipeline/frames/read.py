"""One entry point for every CAN log n2c reads: detect the format, call its reader, return one frames table.

`read_frames(path)` picks the reader from the extension (sniffing content where an extension is shared:
`.log`/`.txt` between candump flavours, `.csv` for GVRET), reads `.gz`-compressed copies of any format
transparently, and hands back the canonical frames table (see `schema.py`) sorted by `t_ns`, plus the
`ParseReport` that accounts for every record it skipped.

The pieces the readers share (loading an input and gunzipping it, the damaged-gzip policy, checking
reader output against the frames contract) are in `common.py`, which the readers import; this module
imports the readers (on first use), never the other way round.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.core.startup import lazy_import
from pipeline.frames.common import read_head, sort_by_time
from pipeline.frames.schema import FrameReadError, ParseReport, conform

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

_SNIFF_BYTES = 64 * 1024


# --------------------------------------------------------------------------------------------------
# format detection


def _extension(path: Path) -> str:
    """The lower-case extension that names the format: `.asc` for both `x.asc` and `x.asc.gz`."""
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        return suffixes[-2] if len(suffixes) > 1 else ""
    return suffixes[-1] if suffixes else ""


def _head(path: Path) -> bytes:
    """The first bytes of the file, gunzipped if it is gzip-compressed (a damaged stream: its intact part)."""
    try:
        return read_head(path, _SNIFF_BYTES)
    except OSError as exc:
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
    ext = _extension(path)
    accepted = ", ".join(f for f in FORMATS if f != "auto")
    if ext in _BY_EXTENSION and _BY_EXTENSION[ext] is not None:
        return _BY_EXTENSION[ext]  # type: ignore[return-value]
    head = _head(path)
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
        from pipeline.frames.candump_console import read_candump_console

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
