"""The candump readers' input: bytes -> runs of whole lines in reusable numpy buffers.

Opening and gunzipping is `pipeline.frames.common.open_input` (a truncated or corrupt gzip stream keeps
what was read before the damage and says so in the report: `_gzip_note`). The stream is read in chunks
of `_CHUNK_BYTES` cut at newlines (`_read_chunks`), each with `_PAD` zeroed bytes around it so the fast
path's fixed-width gathers never leave the buffer; `_lines_frame` turns a chunk's lines (or some of
them) into a polars frame for the tolerant regex paths, and `_read_lines` fetches a few lines again by
number for the report's examples.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np
import pyarrow as pa

from pipeline.core.startup import lazy_import, polars_from_arrow, polars_from_numpy
from pipeline.frames.candump_common import _example
from pipeline.frames.common import InputState, Source, open_input
from pipeline.frames.schema import ParseReport

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

_CHUNK_BYTES = 1 << 21  # 2 MiB of text per numpy pass: the working set stays in cache (measured best)
_PAD = 128  # slack before/after a chunk so fixed-width row gathers never leave the buffer


@dataclass
class _Chunk:
    """Complete lines buf[lo:hi] (hi is one past the last '\\n'), first line number `first_line` (1-based).

    `line_start`/`line_end` (position of each line's '\\n') are found by `split()`, which a worker
    thread may run; `first_line` is filled in by whoever knows how many lines came before.
    """

    buf: np.ndarray
    lo: int
    hi: int
    first_line: int = 0
    line_start: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    line_end: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def split(self) -> _Chunk:
        """Find the line boundaries (idempotent); returns self."""
        if self.line_end.shape[0] == 0 and self.hi > self.lo:
            self.line_end = np.flatnonzero(self.buf[self.lo : self.hi] == 10) + self.lo
            self.line_start = np.empty_like(self.line_end)
            self.line_start[0] = self.lo
            self.line_start[1:] = self.line_end[:-1] + 1
        return self

    @property
    def lines(self) -> int:
        return int(self.line_end.shape[0])


def _rfind_newline(seg: np.ndarray) -> int:
    end = seg.shape[0]
    step = 1 << 16
    while end > 0:
        lo = max(0, end - step)
        hits = np.flatnonzero(seg[lo:end] == 10)
        if hits.size:
            return lo + int(hits[-1])
        end = lo
    return -1


def _read_chunks(fobj: BinaryIO, state: InputState, chunk_bytes: int | None = None,
                 spare: deque | None = None) -> Iterator[_Chunk]:
    """Read the stream in runs of whole lines (the last line gets a '\\n'), each in a buffer of its own.

    Lines are not split yet (see _Chunk.split) and `first_line` is 0: that is left to the consumer, so
    chunks can be parsed in parallel. The pads around each run are zeroed (deterministic gathers).
    Buffers the consumer put back into `spare` are reused (fresh memory costs a page fault per 4 KiB).
    """
    cap = chunk_bytes or _CHUNK_BYTES

    def new_buffer() -> np.ndarray:
        while spare:
            b = spare.pop()
            if b.shape[0] == _PAD + cap + _PAD:
                return b
        b = np.empty(_PAD + cap + _PAD, np.uint8)
        b[:_PAD] = 0
        return b

    buf = new_buffer()
    carry = 0
    eof = False
    while True:
        filled = carry
        while not eof and filled < cap:
            n = fobj.readinto(memoryview(buf)[_PAD + filled : _PAD + cap])
            if not n:
                eof = True
                break
            filled += n
            state.total_bytes += n
        if filled == 0:
            return
        buf[_PAD + filled :] = 0
        if eof:
            hi = _PAD + filled
            if buf[hi - 1] != 10:
                buf[hi] = 10
                hi += 1
        else:
            last = _rfind_newline(buf[_PAD : _PAD + filled])
            if last < 0:  # one line longer than the buffer: grow and keep reading
                cap *= 2
                bigger = np.empty(_PAD + cap + _PAD, np.uint8)
                bigger[:_PAD] = 0
                bigger[_PAD : _PAD + filled] = buf[_PAD : _PAD + filled]
                buf = bigger
                carry = filled
                continue
            hi = _PAD + last + 1
        yield _Chunk(buf, _PAD, hi)
        if eof:
            return
        rest = _PAD + filled - hi
        nxt = new_buffer()
        nxt[_PAD : _PAD + rest] = buf[hi : _PAD + filled]
        buf = nxt
        carry = rest


def _iter_chunks(fobj: BinaryIO, state: InputState, chunk_bytes: int | None = None) -> Iterator[_Chunk]:
    """Sequential runs of whole lines with their boundaries and 1-based line numbers."""
    next_line = 1
    for chunk in _read_chunks(fobj, state, chunk_bytes):
        chunk.split().first_line = next_line
        next_line += chunk.lines
        yield chunk


def _lines_frame(chunk: _Chunk, idx: np.ndarray | None) -> pl.DataFrame:
    """The chunk's lines (all, or those at `idx`) as a polars frame: line, text (ASCII-safe), raw, nonascii.

    Bytes >= 0x80 are replaced by '?' in `text` (no candump field may hold them) and flagged in
    `nonascii`; `raw` keeps the original bytes for verbatim examples in the report. All lines keep
    their '\n' (the regexes allow trailing whitespace); a subset is gathered without it.
    """
    if idx is None:
        n = chunk.line_start.shape[0]
        line_no = np.arange(chunk.first_line, chunk.first_line + n, dtype=np.int64)
        raw = chunk.buf[chunk.lo : chunk.hi].copy()
        offsets = np.empty(n + 1, np.int64)
        offsets[:-1] = chunk.line_start - chunk.lo
        offsets[-1] = chunk.hi - chunk.lo
    else:
        n = idx.shape[0]
        line_no = (idx + chunk.first_line).astype(np.int64)
        starts = chunk.line_start[idx]
        lens = chunk.line_end[idx] - starts
        offsets = np.zeros(n + 1, np.int64)
        np.cumsum(lens, out=offsets[1:])
        raw = chunk.buf[np.arange(offsets[-1], dtype=np.int64) - np.repeat(offsets[:-1] - starts, lens)]
    high = raw >= 128
    if high.any():
        cum = np.zeros(raw.shape[0] + 1, np.int64)
        np.cumsum(high, out=cum[1:])
        nonascii = (cum[offsets[1:]] - cum[offsets[:-1]]) > 0
        text = raw.copy()
        text[high] = 63  # '?'
    else:
        nonascii = np.zeros(n, bool)
        text = raw
    off_buf = pa.py_buffer(offsets)
    text_arr = pa.LargeStringArray.from_buffers(n, off_buf, pa.py_buffer(text))
    raw_arr = pa.LargeBinaryArray.from_buffers(pa.large_binary(), n, [None, off_buf, pa.py_buffer(raw)])
    return pl.DataFrame(
        {
            "line": line_no,
            "text": polars_from_arrow(text_arr, "text"),
            "raw": polars_from_arrow(raw_arr, "raw"),
            "nonascii": polars_from_numpy(nonascii, "nonascii"),
        }
    )


def _read_lines(source: Source, name: str | None, wanted: list[int]) -> dict[int, str]:
    """The text of a few lines by number (second pass, for report examples that were not kept)."""
    out: dict[int, str] = {}
    todo = sorted(set(wanted))
    with open_input(source, name) as (fobj, state):
        for chunk in _iter_chunks(fobj, state):
            n = chunk.line_start.shape[0]
            for w in [w for w in todo if chunk.first_line <= w < chunk.first_line + n]:
                i = w - chunk.first_line
                out[w] = _example(chunk.buf[chunk.line_start[i] : chunk.line_end[i]].tobytes())
            if todo and todo[-1] < chunk.first_line + n:
                break
    return out


def _gzip_note(state: InputState, report: ParseReport) -> None:
    """The input's notes: an empty input, a damaged gzip stream (read up to the damage)."""
    if state.total_bytes == 0:
        report.notes.append("empty input")
    if note := state.gzip_note():
        report.notes.append(note)
