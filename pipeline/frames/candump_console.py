"""Reader for candump's console (screen) output: ``candump [-ta|-tA|-td|-tz|no -t] [-x] [-a] [-8] [-e]
[-c] can0``, parsed with polars regexes (it is not a recording format, so it has no fast path).

One timestamp mode per file (the most common among its CAN records): ``-ta`` epoch seconds, ``-tA``
local wall-clock text, ``-td`` deltas or ``-tz`` offsets (relative), or none (frame index x period).
Every such assumption is written into the report's notes.
"""

from __future__ import annotations

from typing import Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.frames.candump_common import (
    _DROPCOUNT_RE,
    _MAX_SEC,
    _NS,
    CAN_EFF_MASK,
    CAN_ERR_FLAG,
    CAN_SFF_MASK,
    _raise_if_nothing_parsed,
    _Tally,
    _time_exprs,
)
from pipeline.frames.candump_input import _gzip_note, _iter_chunks, _lines_frame, _read_lines
from pipeline.frames.common import Source, open_input
from pipeline.frames.schema import FRAMES_COLUMNS, FrameReadError, ParseReport, conform, empty_frames

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

__all__ = ["read_candump_console"]

_CONSOLE_RE = (
    r"^\s*(?:\((?P<ts>[^)]*)\)\s*)?(?P<bus>\S+)"
    r"(?:\s+(?P<dir>[RT]X)\s+(?P<brs>[-B])\s+(?P<esi>[-E]))?"
    r"\s+(?P<id>[0-9A-Fa-f]{1,8})\s+(?:\[(?P<len>\d{1,2})\]|\{(?P<rawdlc>[0-9A-Fa-f])\})"
    r"(?:\s+(?P<hex>[0-9A-Fa-f]{2}(?:\s+[0-9A-Fa-f]{2})*))?(?P<tail>.*?)\s*$"
)
# -ta: 10+ digit epoch seconds; -td/-tz: "%03ld" seconds; -tA: "%Y-%m-%d %H:%M:%S" local time
_TS_RE = r"^\s*(?:(?P<wall>\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2})|(?P<sec>\d{1,19}))\.(?P<frac>\d{1,9})\s*$"
_ANSI_RE = r"\x1b\[[0-9;]*m"

Relative = Literal["auto", "delta", "zero"]


def _classify_console_lines(lines: pl.DataFrame, strip_ansi: bool) -> pl.DataFrame:
    """Tolerant parse of candump console lines: kind, timestamp parts and frame columns (only those)."""
    text = pl.col("text")
    if strip_ansi:
        text = text.str.replace_all(_ANSI_RE, "")
    g = lines.with_columns(text.alias("text")).with_columns(
        pl.col("text").str.extract_groups(_CONSOLE_RE).alias("_g"),
    )
    g = g.unnest("_g").with_columns(pl.col("ts").str.extract_groups(_TS_RE).alias("_t")).unnest("_t")
    wall_dt = pl.col("wall").str.to_datetime("%Y-%m-%d %H:%M:%S", strict=False)
    g = g.with_columns(
        wall_dt.alias("_wall_dt"),
        pl.col("id").str.to_integer(base=16, strict=False).cast(pl.Int64).alias("_idv"),
        (pl.col("id").str.len_bytes() > 3).alias("extended"),
        (pl.col("len").str.len_bytes() == 2).fill_null(False).alias("fd"),
        pl.col("hex")
        .str.replace_all(" ", "", literal=True)
        .str.decode("hex", strict=False)
        .fill_null(b"")
        .alias("data"),
        pl.col("tail").str.strip_chars().alias("_tail"),
        (pl.col("dir") == "TX").fill_null(False).alias("_tx"),
    )
    ts_kind = (
        pl.when(pl.col("ts").is_null())
        .then(pl.lit("none"))
        .when(pl.col("sec").is_not_null())
        .then(
            pl.when(pl.col("sec").cast(pl.Int64, strict=False).fill_null(_MAX_SEC + 1) > _MAX_SEC)
            .then(pl.lit("badts"))
            .when(pl.col("sec").str.len_bytes() >= 10)
            .then(pl.lit("abs"))
            .otherwise(pl.lit("rel"))
        )
        .when(pl.col("_wall_dt").is_not_null())
        .then(pl.lit("wall"))
        .otherwise(pl.lit("badts"))
    )
    nbytes = pl.col("data").bin.size()
    declared = pl.col("len").cast(pl.Int64, strict=False)
    rawdlc = pl.col("rawdlc").str.to_integer(base=16, strict=False).cast(pl.Int64)
    expect = pl.when(declared.is_not_null()).then(declared).otherwise(pl.min_horizontal(rawdlc, pl.lit(8)))
    idv, ext, tail = pl.col("_idv"), pl.col("extended"), pl.col("_tail")
    error = ext & ((idv & CAN_ERR_FLAG) != 0)
    remote = tail == "remote request"
    ascii_tail = (tail == "") | (
        tail.str.starts_with("'") & tail.str.ends_with("'") & (tail.str.len_bytes() >= 2)
    )
    len_ok = pl.when(pl.col("fd")).then(declared <= 64).otherwise(expect <= 8) & (nbytes == expect)
    id_ok = idv.is_not_null() & (ext | (idv <= CAN_SFF_MASK))
    unmatched = pl.col("bus").is_null()
    kind = (
        pl.when(unmatched & pl.col("text").str.contains(r"^\s*$"))
        .then(pl.lit("blank"))
        .when(pl.col("text").str.starts_with("\t"))
        .then(pl.lit("tab"))
        .when(unmatched & pl.col("text").str.contains(r"^\s*#"))
        .then(pl.lit("comment"))
        .when(unmatched & pl.col("text").str.contains(_DROPCOUNT_RE))
        .then(pl.lit("dropcount"))
        .when(pl.col("nonascii") | unmatched | ~id_ok | (pl.col("ts_kind") == "badts"))
        .then(pl.lit("bad"))
        .when(error)
        .then(pl.lit("error"))
        .when(remote & ~pl.col("fd") & pl.col("hex").is_null() & (expect <= 8))
        .then(pl.lit("remote"))
        .when(~remote & len_ok & ascii_tail)
        .then(pl.lit("frame"))
        .otherwise(pl.lit("bad"))
    )
    g = g.with_columns(ts_kind.alias("ts_kind"))
    g = g.with_columns(kind.alias("kind"))
    return g.select(
        "line",
        "kind",
        "ts_kind",
        pl.col("sec").alias("_sec"),
        pl.col("frac").alias("_frac"),
        "_wall_dt",
        "bus",
        pl.when(ext).then(idv & CAN_EFF_MASK).otherwise(idv).alias("id"),
        "extended",
        "fd",
        nbytes.alias("dlc"),
        "data",
        "_tx",
        pl.when(pl.col("kind") == "dropcount")
        .then(pl.col("text").str.extract(_DROPCOUNT_RE, 1).cast(pl.Int64, strict=False))
        .alias("_dropped"),
        pl.when(pl.col("kind").is_in(["bad", "tab"])).then(pl.col("raw")).alias("raw"),
    )


def _mark_continuations(cls: pl.DataFrame) -> pl.DataFrame:
    """Tab-indented lines right after an error frame are candump -e descriptions, not bad lines."""
    tab = pl.col("kind") == "tab"
    run_start = tab & ~tab.shift(1, fill_value=False)
    after_error = pl.when(run_start).then(pl.col("kind").shift(1) == "error").otherwise(None)
    flag = pl.when(tab).then(after_error.forward_fill()).otherwise(False).fill_null(False)
    return cls.with_columns(
        pl.when(tab & flag)
        .then(pl.lit("continuation"))
        .when(tab)
        .then(pl.lit("bad"))
        .otherwise("kind")
        .alias("kind")
    )


def read_candump_console(
    source: Source,
    *,
    period_s: float | None = None,
    tz: str = "UTC",
    relative: Relative = "auto",
    name: str | None = None,
) -> tuple[pl.DataFrame, ParseReport]:
    """Read candump console output (``candump [-ta|-tA|-td|-tz|no -t] [-x] [-a] [-8] [-e] [-c] can0``).

    ``-ta`` gives UTC epoch times; ``-tA`` wall-clock text is read as local time in `tz`; ``-td`` deltas
    are summed and ``-tz`` offsets kept, both relative to 0 (`relative` says which; "auto" reads
    non-decreasing times as -tz); without timestamps t = frame index x `period_s`, which is then
    required. Every such assumption is written into the report's notes.
    """
    try:
        zone = ZoneInfo(tz)
    except (ZoneInfoNotFoundError, ValueError) as exc:
        raise ValueError(
            f"unknown time zone {tz!r} (use an IANA name such as 'UTC' or 'Europe/Berlin')"
        ) from exc
    if relative not in ("auto", "delta", "zero"):
        raise ValueError(f"relative must be 'auto', 'delta' or 'zero', not {relative!r}")
    with open_input(source, name) as (fobj, state):
        report = ParseReport(source=state.label)
        tally = _Tally(report)
        parts: list[pl.DataFrame] = []
        for chunk in _iter_chunks(fobj, state):
            lines = _lines_frame(chunk, None)
            strip_ansi = bool((chunk.buf[chunk.lo : chunk.hi] == 27).any())
            parts.append(_classify_console_lines(lines, strip_ansi))
    _gzip_note(state, report)
    if not parts:
        df = conform(empty_frames())
        tally.finish(df, "candump console")
        return df, report
    cls = _mark_continuations(pl.concat(parts, how="vertical_relaxed"))
    # one timestamp mode per file: the most common among CAN records; records in another mode are bad
    records = cls.filter(pl.col("kind").is_in(["frame", "remote", "error"]))
    mode = "none"
    if records.height:
        counts = records["ts_kind"].value_counts().sort(["count", "ts_kind"], descending=[True, False])
        mode = counts["ts_kind"][0]
    cls = cls.with_columns(
        pl.when(pl.col("kind").is_in(["frame", "remote", "error"]) & (pl.col("ts_kind") != mode))
        .then(pl.lit("bad"))
        .otherwise("kind")
        .alias("kind")
    )
    frames = tally.add_residual(cls, fetch=lambda wanted: _read_lines(source, name, wanted))
    _raise_if_nothing_parsed(report, frames.height, "candump console output")
    records = cls.filter(pl.col("kind").is_in(["frame", "remote", "error"]))
    frames = frames.with_columns(_console_times(records, frames, mode, period_s, zone, tz, relative, report))
    df = conform(frames.select(list(FRAMES_COLUMNS)))
    tally.finish(df, "candump console")
    return df, report


def _console_times(
    records: pl.DataFrame,
    frames: pl.DataFrame,
    mode: str,
    period_s: float | None,
    zone: ZoneInfo,
    tz: str,
    relative: Relative,
    report: ParseReport,
) -> pl.Series:
    """t_ns for each kept console frame under the file's timestamp mode (notes every assumption)."""
    if mode == "none":
        if period_s is None:
            raise FrameReadError(
                f"{report.source}: candump console output has no timestamps; pass period_s (seconds "
                "between frames) to synthesise them, or record with candump -ta"
            )
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        period_ns = round(period_s * _NS)
        report.notes.append(
            f"no timestamps in the input: t_ns is synthetic, frame index x period_s = {period_s} s "
            f"({period_ns} ns), starting at 0; not UTC epoch"
        )
        return pl.Series("t_ns", np.arange(frames.height, dtype=np.int64) * period_ns)
    if mode == "wall":
        local = {
            amb: pl.col("_wall_dt").dt.replace_time_zone(tz, ambiguous=amb, non_existent="null").dt.epoch("s")
            for amb in ("earliest", "latest")
        }
        wall = frames.select(local["earliest"].alias("_epoch_s"), local["latest"].alias("_late"), "_frac")
        gap = int(wall["_epoch_s"].null_count())
        if gap:
            raise FrameReadError(
                f"{report.source}: {gap} wall-clock timestamps do not exist in {tz} "
                "(skipped by a DST change); "
                "pass the time zone the recording machine used"
            )
        report.notes.append(
            f"wall-clock timestamps (candump -tA) read as local time in {zone.key}, converted to UTC epoch"
        )
        ambiguous = int((wall["_epoch_s"] != wall["_late"]).sum())
        if ambiguous:
            report.notes.append(
                f"{ambiguous} frames fall in a repeated DST hour of {tz}; the earlier one was used"
            )
        t, _ = _time_exprs("_epoch_s", "_frac")
        return wall.select(t.alias("t_ns")).to_series()
    t, valid = _time_exprs("_sec", "_frac")
    if mode == "abs":
        return frames.select(t.alias("t_ns")).to_series()
    rel = records.select("kind", t.alias("t"))
    tv = rel["t"].to_numpy()
    if relative == "auto":
        relative = "zero" if (tv.size < 2 or bool((np.diff(tv) >= 0).all())) else "delta"
        how = (
            "non-decreasing, so read as -tz offsets"
            if relative == "zero"
            else "not monotonic, so read as -td deltas"
        )
        report.notes.append(f"relative timestamps auto-detected: {how} (pass relative= to override)")
    if relative == "delta":
        rel = rel.with_columns(pl.col("t").cum_sum())
        report.notes.append(
            "timestamps are candump -td deltas, summed from 0 at the first frame: relative, not UTC epoch"
        )
        if report.bad:
            report.notes.append(
                "bad lines lie between delta-timestamped frames: times after them miss the lost deltas"
            )
    else:
        report.notes.append(
            "timestamps are candump -tz offsets from the first frame: relative, not UTC epoch"
        )
    kept = rel.filter(pl.col("kind") == "frame")
    return kept["t"].alias("t_ns")
