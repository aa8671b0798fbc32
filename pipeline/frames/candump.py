"""Readers for can-utils' candump text: the ``-l``/``-L`` log format (here) and the console format.

The log reader is n2c's hot path and never loops over lines in Python. The file is read in chunks
of 2 MiB cut at newlines, parsed by a pool of threads (numpy releases the GIL in its array operations);
in each chunk the lines that share a header layout (timestamp widths and interface name, usually all of
them) are parsed together with numpy: one fixed-width gather per line fetches the header, timestamps
are converted eight digits at a time in uint64 lanes, and payloads are decoded two hex digits per table
lookup straight into Arrow binary views. Lines in any other layout (padded interface names, tabs,
dotted data, ...) fall through to a tolerant polars regex pass that accepts what can-utils'
``parse_canframe`` accepts and counts everything else as bad.

`read_candump_log` gives one frames table; `CandumpLogChunks` (`iter_candump_log`) the same frames as
tables of a bounded size, or, with ``grouped=True``, as `GroupedFrames` sorted by (bus, id) in the
parsing threads, which FrameDecoder.decode_grouped decodes without a frames table in between. Line
numbers, reports and back-in-time counts are file-global in every mode.

The console reader parses candump's screen output (``candump -ta/-tA/-td/-tz``, ``-x``, ``-a``,
``-8``, ``-e``, ``-c``) with polars regexes.

Timestamps are exact: ``(1600000000.999999)`` becomes ``1600000000999999000`` ns via integer digit
arithmetic, never via float. A truncated or corrupt gzip input keeps what was read before the damage and
says so in the report (the policy of every reader: `pipeline.frames.common`).

The modules, in the order the bytes go through them:

- `candump_input.py`: input and gzip handling, chunks of whole lines, lines as polars frames;
- `candump_fast.py`: the vectorised numpy parse of one chunk of log lines;
- `candump.py` (this module): the tolerant regex path for the other log lines, the threaded chunk
  pipeline, assembling frames tables, `CandumpLogChunks`, `read_candump_log`, `sniff_candump`;
- `candump_groups.py`: the grouped hand-off to the decoder (`GroupedFrames`);
- `candump_console.py`: the console reader (`read_candump_console`);
- `candump_common.py`: what the log and console readers share (id flags, exact times, the report tally).

Everything public is importable from here.
"""

from __future__ import annotations

import itertools
import os
import re
from collections import deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import pyarrow as pa

from pipeline.core.startup import lazy_import, polars_from_arrow, polars_from_numpy
from pipeline.frames.candump_common import (
    _DROPCOUNT_RE,
    _NS,
    CAN_EFF_MASK,
    CAN_ERR_FLAG,
    CAN_RTR_FLAG,
    CAN_SFF_MASK,
    _count_behind,
    _raise_if_nothing_parsed,
    _Tally,
    _time_exprs,
)
from pipeline.frames.candump_console import _ANSI_RE, _CONSOLE_RE, read_candump_console
from pipeline.frames.candump_fast import _parse_log_fast, _Parsed
from pipeline.frames.candump_groups import GroupedFrames, _group_parsed, _group_with_slow
from pipeline.frames.candump_input import (
    _CHUNK_BYTES,
    _Chunk,
    _gzip_note,
    _lines_frame,
    _read_chunks,
)
from pipeline.frames.common import GZIP_MAGIC, InputState, Source, open_input, read_head
from pipeline.frames.schema import (
    FRAMES_COLUMNS,
    FrameReadError,
    ParseReport,
    conform,
    empty_frames,
    frames_schema,
)

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

__all__ = ["CandumpLogChunks", "GroupedFrames", "iter_candump_log", "read_candump_log",
           "read_candump_console", "sniff_candump"]


# ------------------------------------------------------------------------------ log: tolerant path

_LOG_LINE_RE = (
    r"^\s*\(\s*(?P<sec>\d{1,19})(?:\.(?P<frac>\d*))?\s*\)\s+(?P<bus>\S+)\s+"
    r"(?P<id>[0-9A-Fa-f]{1,8})#(?P<payload>\S*?)(?:\s+(?P<dir>[RrTt]))?\s*$"
)
_HEX_DIGIT = r"^[0-9A-Fa-f]$"


def _classify_log_lines(lines: pl.DataFrame) -> pl.DataFrame:
    """Tolerant parse of log lines (vectorised regex): adds `kind` and the frame columns."""
    g = lines.with_columns(
        pl.col("text").str.strip_chars().alias("_stripped"),
        pl.col("text").str.extract_groups(_LOG_LINE_RE).alias("_g"),
    ).unnest("_g")
    idv = pl.col("id").str.to_integer(base=16, strict=False).cast(pl.Int64)
    ext = pl.col("id").str.len_bytes() > 3
    payload = pl.col("payload")
    fd = payload.str.starts_with("#")
    body = pl.when(fd).then(payload.str.slice(2)).otherwise(payload)
    t_ns, t_ok = _time_exprs("sec", "frac")
    g = g.with_columns(
        t_ns.alias("t_ns"),
        t_ok.alias("_t_ok"),
        idv.alias("_idv"),
        ext.alias("extended"),
        fd.alias("fd"),
        (~fd | payload.str.slice(1, 1).str.contains(_HEX_DIGIT)).alias("_flags_ok"),
        body.alias("_body"),
        (pl.col("dir").str.to_lowercase() == "t").fill_null(False).alias("_tx"),
    )
    body = pl.col("_body")
    has_len8 = ~pl.col("fd") & body.str.contains(r"_[0-9A-Fa-f]$")
    hexs = pl.when(has_len8).then(body.str.slice(0, body.str.len_bytes() - 2)).otherwise(body)
    data = hexs.str.replace_all(".", "", literal=True).str.decode("hex", strict=False)
    g = g.with_columns(data.alias("data"), has_len8.alias("_len8"))
    nbytes = pl.col("data").bin.size()
    idv = pl.col("_idv")
    extended = pl.col("extended")
    error = extended & ((idv & CAN_ERR_FLAG) != 0)
    rtr_text = ~pl.col("fd") & body.str.contains("^[Rr]")
    remote = rtr_text | (extended & ((idv & CAN_RTR_FLAG) != 0))
    rtr_ok = ~rtr_text | body.str.contains(r"^[Rr][0-8]?(?:_[0-9A-Fa-f])?$")
    id_ok = idv.is_not_null() & (extended | (idv <= CAN_SFF_MASK))
    frame_ok = (
        pl.col("_flags_ok")
        & pl.col("data").is_not_null()
        & (nbytes <= pl.when(pl.col("fd")).then(64).otherwise(8))
        & (~pl.col("_len8") | (nbytes == 8))
    )
    stripped = pl.col("_stripped")
    kind = (
        pl.when(stripped.str.len_bytes() == 0)
        .then(pl.lit("blank"))
        .when(stripped.str.starts_with("#"))
        .then(pl.lit("comment"))
        .when(stripped.str.contains(_DROPCOUNT_RE))
        .then(pl.lit("dropcount"))
        .when(pl.col("nonascii") | pl.col("sec").is_null() | ~pl.col("_t_ok") | ~id_ok)
        .then(pl.lit("bad"))
        .when(error)
        .then(pl.lit("error"))
        .when(remote & rtr_ok)
        .then(pl.lit("remote"))
        .when(~remote & frame_ok)
        .then(pl.lit("frame"))
        .otherwise(pl.lit("bad"))
    )
    return g.with_columns(
        kind.alias("kind"),
        pl.when(extended).then(idv & CAN_EFF_MASK).otherwise(idv).alias("id"),
        nbytes.alias("dlc"),
        stripped.str.extract(_DROPCOUNT_RE, 1).cast(pl.Int64, strict=False).alias("_dropped"),
    )


# ------------------------------------------------------------------------------ log: assembly


def _frames_from_arrays(parts: list[_Parsed], with_line: bool) -> pl.DataFrame:
    """One polars frames table (plus `line` if asked) from the chunks' numpy arrays.

    The payload column is built as an Arrow BinaryView array from the views the decoder wrote, which
    polars takes over without re-encoding (it stores binary data as views itself).
    """
    names: dict[str, int] = {}
    codes = []
    data_buffers = []
    views = []
    for p in parts:
        remap = np.array([names.setdefault(nm, len(names)) for nm in p.bus_names], np.uint32)
        codes.append(remap[p.bus_code] if p.bus_code.size else np.zeros(0, np.uint32))
        v = p.views
        if p.long_data.size:  # point this chunk's long payloads at its own data buffer
            v = v.copy()
            lg = np.flatnonzero(p.dlc > 12)
            v[lg, 8:12] = np.array([len(data_buffers)], "<i4").view(np.uint8)
            data_buffers.append(pa.py_buffer(p.long_data))
        views.append(v)

    def cat(attr: str) -> np.ndarray:
        return (getattr(parts[0], attr) if len(parts) == 1
                else np.concatenate([getattr(p, attr) for p in parts]))

    dlc = cat("dlc")
    n = dlc.shape[0]
    all_views = np.concatenate(views) if views else np.zeros((0, 16), np.uint8)
    data = pa.Array.from_buffers(pa.binary_view(), n, [None, pa.py_buffer(all_views), *data_buffers])
    if len(names) == 1:
        bus = pl.Series("bus", list(names), pl.String).new_from_index(0, n)
    elif n:
        bus = pl.Series("bus", list(names), pl.String).gather(polars_from_numpy(np.concatenate(codes)))
    else:
        bus = pl.Series("bus", [], pl.String)
    cols = {
        "t_ns": polars_from_numpy(cat("t_ns").astype(np.int64, copy=False), "t_ns"),
        "bus": bus,
        "id": polars_from_numpy(cat("can_id").astype(np.uint32, copy=False), "id"),
        "extended": polars_from_numpy(cat("extended"), "extended"),
        "fd": polars_from_numpy(cat("fd"), "fd"),
        "dlc": polars_from_numpy(dlc.astype(np.uint8, copy=False), "dlc"),
        "data": polars_from_arrow(data, "data"),
    }
    if with_line:
        cols["line"] = polars_from_numpy(cat("line").astype(np.int64, copy=False), "line")
    return pl.DataFrame(cols)


def _assemble(fast: list[_Parsed], slow: list[pl.DataFrame]) -> pl.DataFrame:
    """Concatenate the fast-path arrays and the tolerant path's rows into one table in file order."""
    if not fast:
        return conform(empty_frames())
    if not slow:
        return conform(_frames_from_arrays(fast, with_line=False))
    cols = ["line", *FRAMES_COLUMNS]
    both = [_frames_from_arrays(fast, with_line=True).select(cols)]
    both += [s.select(cols).cast(frames_schema()) for s in slow]
    return conform(pl.concat(both).sort("line", maintain_order=True))


# ------------------------------------------------------------------------------------- log reader

_READ_WORKERS = max(1, min(4, os.cpu_count() or 1))


def _parse_chunk(chunk: _Chunk, grouped: bool = False) -> tuple[_Parsed, GroupedFrames | None]:
    """Worker: split a chunk into lines and parse it (line numbers relative to the chunk, 0-based),
    and with `grouped` also group its frames by key while they are still in cache."""
    parsed = _parse_log_fast(chunk.split())
    return parsed, (_group_parsed(parsed) if grouped else None)


def _parsed_chunks(fobj: BinaryIO, state: InputState, workers: int = _READ_WORKERS, grouped: bool = False
                   ) -> Iterator[tuple[_Chunk, _Parsed, GroupedFrames | None]]:
    """(chunk, parse, its groups or None) in file order with 1-based file line numbers; parsed `workers`
    at a time in threads.

    numpy releases the GIL inside its array operations, so parallel chunks use several cores. A pool
    is started only once a second chunk exists (small inputs stay single-threaded). A chunk's buffer is
    reused once the next item is requested: consumers copy what they keep.
    """
    spare: deque = deque()  # buffers of chunks the consumer is done with
    chunks = _read_chunks(fobj, state, _CHUNK_BYTES, spare=spare)  # read here at call time: tests shrink it
    first = next(chunks, None)
    if first is None:
        return
    second = next(chunks, None)
    next_line = 1

    def numbered(chunk: _Chunk, result: tuple[_Parsed, GroupedFrames | None]
                 ) -> tuple[_Chunk, _Parsed, GroupedFrames | None]:
        nonlocal next_line
        parsed, groups = result
        chunk.first_line = next_line
        parsed.line = parsed.line + next_line
        if groups is not None:
            groups.shift_lines(next_line)
        next_line += chunk.lines
        return chunk, parsed, groups

    if second is None or workers <= 1:
        for chunk in (first,) if second is None else itertools.chain((first, second), chunks):
            yield numbered(chunk, _parse_chunk(chunk, grouped))
            spare.append(chunk.buf)
        return
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="n2c-candump") as pool:
        pending: deque = deque()
        for chunk in itertools.chain((first, second), chunks):
            pending.append((chunk, pool.submit(_parse_chunk, chunk, grouped)))
            if len(pending) > 2 * workers:
                chunk0, fut = pending.popleft()
                yield numbered(chunk0, fut.result())
                spare.append(chunk0.buf)
        while pending:
            chunk0, fut = pending.popleft()
            yield numbered(chunk0, fut.result())
            spare.append(chunk0.buf)


class CandumpLogChunks:
    """The frames of a candump ``-l``/``-L`` log as tables of about `chunk_frames` rows each, in file order.

    Iterate once. Each table is a frames table (see schema.py) of whole 2 MiB text chunks, so it holds
    `chunk_frames` rows or a few ten thousand more (None: the whole file in one table). Line numbers in
    `report` are file-global, and `report` is complete once the iteration has ended: it is exactly the
    report `read_candump_log` gives for the same input (that function is the one-table case of this).
    With `grouped=True` each item is instead a list of GroupedFrames (one per text chunk, grouped by
    key in the parsing threads) for FrameDecoder.decode_grouped. `behind` counts frames whose timestamp
    is earlier than the one before them in file order (complete after the iteration, like `report`).
    """

    def __init__(self, source: Source, *, name: str | None = None, chunk_frames: int | None = None,
                 grouped: bool = False) -> None:
        if chunk_frames is not None and chunk_frames < 1:
            raise ValueError(f"chunk_frames must be >= 1 or None, got {chunk_frames}")
        self._source = source
        self._name = name
        self.chunk_frames = chunk_frames
        self.grouped = grouped
        self.report = ParseReport(source=name or (str(source) if isinstance(source, str | Path)
                                                  else "<bytes>"))
        self.behind = 0
        self._started = False

    def __iter__(self) -> Iterator[Any]:
        if self._started:
            raise RuntimeError("a CandumpLogChunks can be iterated only once")
        self._started = True
        frames = behind = 0
        last_t: int | None = None
        first_t: int | None = None
        grouped = self.grouped

        def seen(t: np.ndarray) -> None:  # file-order timestamps of the next frames
            nonlocal frames, behind, last_t, first_t
            if t.shape[0]:
                frames += t.shape[0]
                behind += _count_behind(t, last_t)
                first_t = int(t[0]) if first_t is None else first_t
                last_t = int(t[-1])

        with open_input(self._source, self._name) as (fobj, state):
            report = self.report = ParseReport(source=state.label)
            tally = _Tally(report)
            fast: list[_Parsed] = []
            slow: list[pl.DataFrame] = []
            parts: list[GroupedFrames] = []
            held = 0
            for chunk, parsed, groups in _parsed_chunks(fobj, state, grouped=grouped):
                report.remote += parsed.remote
                report.error_frames += parsed.error
                tally.tx += parsed.tx
                found = None
                if parsed.residual.size:
                    found = tally.add_residual(_classify_log_lines(_lines_frame(chunk, parsed.residual)))
                    found = found.select("line", *FRAMES_COLUMNS) if found.height else None
                if grouped:
                    if found is None:
                        part = groups
                        seen(parsed.t_ns)
                    else:
                        part, t = _group_with_slow(parsed, found)
                        seen(t)
                    parts.append(part)
                    held += int(part.bounds[-1])
                else:
                    if found is not None:
                        slow.append(found)
                        held += found.height
                    fast.append(parsed)
                    held += parsed.t_ns.shape[0]
                if self.chunk_frames is not None and held >= self.chunk_frames:
                    if grouped:
                        out, parts, held = parts, [], 0
                        yield out
                        continue
                    df = _assemble(fast, slow)
                    fast, slow, held = [], [], 0
                    seen(df["t_ns"].to_numpy())
                    yield df
            last: Any = None
            if grouped:
                last = parts if held else None
            elif fast:
                df = _assemble(fast, slow)
                seen(df["t_ns"].to_numpy())
                last = df if df.height else None
        _gzip_note(state, report)
        _raise_if_nothing_parsed(report, frames, "a candump log")
        tally.finish(None, "candump log", frames=frames, behind=behind)
        self.behind = behind
        if first_t is not None and first_t < 100_000_000 * _NS:
            report.notes.append(
                "timestamps are small (before 1973): the log was probably written with a relative clock "
                "(candump -tz), so t_ns is not UTC epoch"
            )
        if last is not None:
            yield last


def iter_candump_log(source: Source, *, name: str | None = None, chunk_frames: int | None = 5_000_000
                     ) -> CandumpLogChunks:
    """The frames of a candump log in tables of about `chunk_frames` rows (memory bounded by the chunk).

    Same parsing, line numbering and report as read_candump_log; the report (`.report` of the result)
    is complete after the last table.
    """
    return CandumpLogChunks(source, name=name, chunk_frames=chunk_frames)


def read_candump_log(source: Source, *, name: str | None = None) -> tuple[pl.DataFrame, ParseReport]:
    """Read a candump ``-l``/``-L`` log (``(1600000000.123456) can0 1F4#0011...``) into the frames table.

    Accepts 3/8-digit ids, CAN FD ``##<flags>``, remote ``R``/``R<n>`` and error frames (counted, not
    kept), the ``_<dlc>`` len8_dlc suffix, python-can's and ``candump -x``'s trailing `` R``/`` T``,
    CRLF, blank and ``#`` comment lines, ``DROPCOUNT`` lines (noted), and gzip input. Rows keep file order.
    """
    chunks = CandumpLogChunks(source, name=name, chunk_frames=None)
    tables = list(chunks)
    if not tables:
        return conform(empty_frames()), chunks.report
    return (tables[0] if len(tables) == 1 else pl.concat(tables)), chunks.report


# ------------------------------------------------------------------------------------------ sniffing

_SNIFF_LOG = re.compile(_LOG_LINE_RE)
_SNIFF_CONSOLE = re.compile(_CONSOLE_RE)


def sniff_candump(head: bytes) -> str | None:
    """Guess the format of a file from its first bytes: "candump" (log), "candump-console" or None."""
    if head[:2] == GZIP_MAGIC:
        try:
            head = read_head(head, 1 << 20)
        except FrameReadError:  # damaged before its first byte
            return None
    text = head.decode("utf-8", errors="replace")
    lines = text.splitlines()
    if len(lines) > 1 and not text.endswith(("\n", "\r")):
        lines = lines[:-1]  # the last line may be cut off
    log = console = other = 0
    for line in lines[:64]:
        s = line.strip()
        if not s or s.startswith("#") or s.startswith("DROPCOUNT") or line.startswith("\t"):
            continue
        s = re.sub(_ANSI_RE, "", line)
        if _SNIFF_LOG.match(s):
            log += 1
        elif _SNIFF_CONSOLE.match(s):
            console += 1
        else:
            other += 1
    if log and log >= console + other:
        return "candump"
    if console and console >= log + other:
        return "candump-console"
    return None
