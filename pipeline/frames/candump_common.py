"""What both candump readers (the log reader in `candump.py`, the console reader in `candump_console.py`)
share: linux/can.h's id flags, exact decimal-time arithmetic in polars, the DROPCOUNT line, and the tally
of everything counted while reading, which becomes the input's `ParseReport`.

Timestamps are exact: ``(1600000000.999999)`` becomes ``1600000000999999000`` ns via integer digit
arithmetic, never via float.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.frames.schema import FrameReadError, ParseReport

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

# linux/can.h
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CAN_SFF_MASK = 0x7FF

_NS = 1_000_000_000
_MAX_SEC = 9_223_372_035  # largest whole second whose ns still fits in int64
_MAX_BAD_KEEP = 5

_DROPCOUNT_RE = r"^\s*DROPCOUNT: dropped (\d+) CAN frame"


def _example(raw: bytes) -> str:
    """A line as the report quotes it (bytes that are not UTF-8 replaced, no line end)."""
    return raw.decode("utf-8", errors="replace").rstrip("\r\n")


def _time_exprs(sec_col: str, frac_col: str) -> tuple[pl.Expr, pl.Expr]:
    """(t_ns, valid) from decimal seconds text and fraction text, with integer arithmetic only."""
    sec = pl.col(sec_col).cast(pl.Int64, strict=False)
    frac = pl.col(frac_col).fill_null("").str.slice(0, 9).str.pad_end(9, "0").cast(pl.Int64, strict=False)
    valid = sec.is_not_null() & (sec <= _MAX_SEC) & frac.is_not_null()
    return sec * _NS + frac, valid


@dataclass
class _Tally:
    """Everything counted while reading, turned into a ParseReport at the end."""

    report: ParseReport
    comments: int = 0
    dropped_lines: int = 0
    dropped_frames: int = 0
    continuation: int = 0
    tx: int = 0
    bad_first_line: str | None = None

    def add_residual(self, cls: pl.DataFrame, fetch=None) -> pl.DataFrame:
        """Count a classified residual frame's kinds; return its 'frame' rows.

        `fetch(line_numbers) -> {line: text}` supplies examples for bad rows whose raw text was not kept.
        """
        r = self.report
        counts = dict(cls.group_by("kind").len().iter_rows())
        r.remote += counts.get("remote", 0)
        r.error_frames += counts.get("error", 0)
        self.comments += counts.get("comment", 0)
        self.continuation += counts.get("continuation", 0)
        if counts.get("dropcount", 0):
            self.dropped_lines += counts["dropcount"]
            self.dropped_frames += int(
                cls.filter(pl.col("kind") == "dropcount")["_dropped"].fill_null(0).sum()
            )
        if counts.get("bad", 0):
            bad = cls.filter(pl.col("kind") == "bad")
            head = bad.head(max(0, _MAX_BAD_KEEP - len(r.bad_examples)))
            raws, nums = head["raw"].to_list(), head["line"].to_list()
            missing = [n for n, raw in zip(nums, raws, strict=True) if raw is None]
            fetched = fetch(missing) if missing and fetch else {}
            examples = [
                _example(raw) if raw is not None else fetched.get(n, "")
                for n, raw in zip(nums, raws, strict=True)
            ]
            r.add_bad(bad["line"].to_list(), examples)
        if "_tx" in cls.columns:
            self.tx += int(cls.filter(pl.col("kind") == "frame")["_tx"].sum())
        return cls.filter(pl.col("kind") == "frame")

    def finish(self, df: pl.DataFrame | None, fmt: str, *, frames: int = 0, behind: int = 0) -> ParseReport:
        """Fill totals and notes: from the whole table `df`, or (df None) from counts kept while streaming."""
        r = self.report
        if df is not None:
            frames = df.height
            behind = _count_behind(df["t_ns"].to_numpy()) if df.height > 1 else 0
        r.frames = frames
        r.records = r.frames + r.remote + r.error_frames + r.bad
        if self.comments:
            r.notes.append(f"{self.comments} comment lines ('#...') skipped")
        if self.dropped_lines:
            r.notes.append(
                f"candump reported {self.dropped_frames} CAN frames dropped by the kernel "
                f"({self.dropped_lines} DROPCOUNT lines); those frames are missing from the recording"
            )
        if self.continuation:
            r.notes.append(f"{self.continuation} error-frame description lines (candump -e) skipped")
        if self.tx:
            r.notes.append(f"{self.tx} frames are marked as transmitted (T/TX) by the logging host")
        if r.records == 0 and r.bad == 0:
            r.notes.append(f"no CAN records in {fmt} input")
        if behind:
            r.notes.append(f"{behind} frames have a timestamp earlier than the frame before them "
                           "(file order kept)")
        return r


def _count_behind(t: np.ndarray, before: int | None = None) -> int:
    """How many timestamps are smaller than the one before them (`before`: the previous chunk's last one)."""
    n = int(np.count_nonzero(t[1:] < t[:-1])) if t.shape[0] > 1 else 0
    if before is not None and t.shape[0] and int(t[0]) < before:
        n += 1
    return n


def _raise_if_nothing_parsed(report: ParseReport, frames: int, fmt: str) -> None:
    """A non-empty input of which no line is a CAN record is the wrong file or format: say so."""
    if report.bad and frames + report.remote + report.error_frames == 0:
        first = report.bad_examples[0] if report.bad_examples else ""
        raise FrameReadError(
            f"{report.source}: no line parses as {fmt}; {report.bad} bad lines, "
            f"first (line {report.bad_lines[0]}): {first!r}"
        )
