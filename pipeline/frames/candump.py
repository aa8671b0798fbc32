"""Vectorised readers for can-utils' candump text: the ``-l``/``-L`` log format and the console format.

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
arithmetic, never via float.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import os
import re
import zlib
from collections import deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np
import pyarrow as pa
from numpy.lib.stride_tricks import as_strided

from pipeline._startup import lazy_import, polars_from_arrow, polars_from_numpy
from pipeline.frames.schema import (
    FRAMES_COLUMNS,
    FrameReadError,
    ParseReport,
    conform,
    empty_frames,
    frames_schema,
)

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

__all__ = ["CandumpLogChunks", "GroupedFrames", "iter_candump_log", "read_candump_log", "read_candump_console", "sniff_candump"]

Source = str | Path | bytes | bytearray | memoryview

# linux/can.h
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CAN_SFF_MASK = 0x7FF

_NS = 1_000_000_000
_MAX_SEC = 9_223_372_035  # largest whole second whose ns still fits in int64
_CHUNK_BYTES = 1 << 21  # 2 MiB of text per numpy pass: the working set stays in cache (measured best)
_PAD = 128  # slack before/after a chunk so fixed-width row gathers never leave the buffer
_MAX_BAD_KEEP = 5

_HEXVAL = np.full(256, 255, np.uint8)
for _i, _c in enumerate(b"0123456789"):
    _HEXVAL[_c] = _i
for _i, _c in enumerate(b"abcdef"):
    _HEXVAL[_c] = 10 + _i
    _HEXVAL[_c - 32] = 10 + _i

_GZIP_MAGIC = b"\x1f\x8b"


# --------------------------------------------------------------------------------------------- input


@dataclass
class _InputState:
    """Where the bytes come from and what happened while reading them."""

    label: str
    gzip_problem: str | None = None
    total_bytes: int = 0


class _Gunzip(io.RawIOBase):
    """Streaming gzip decoder that keeps every byte before a truncation or corruption (and says so).

    A recording cut off by a power loss is common; gzip.GzipFile would raise and lose the last block.
    Multi-member streams (``cat a.gz b.gz``) are read through.
    """

    def __init__(self, raw: BinaryIO, state: _InputState):
        self._raw = raw
        self._state = state
        self._dec = zlib.decompressobj(16 + zlib.MAX_WBITS)
        self._pending = memoryview(b"")
        self._done = False
        self._consumed = 0

    def readable(self) -> bool:
        return True

    def _refill(self) -> None:
        comp = self._raw.read(1 << 20)
        if not comp:
            if not self._dec.eof:
                self._state.gzip_problem = "truncated"
            self._done = True
            return
        out = []
        try:
            if self._dec.eof:
                self._dec = zlib.decompressobj(16 + zlib.MAX_WBITS)
            out.append(self._dec.decompress(comp))
            while self._dec.eof and self._dec.unused_data:
                rest = self._dec.unused_data
                self._dec = zlib.decompressobj(16 + zlib.MAX_WBITS)
                out.append(self._dec.decompress(rest))
        except zlib.error as exc:
            self._state.gzip_problem = f"corrupt near compressed byte {self._consumed} ({exc})"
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


@contextlib.contextmanager
def _open_binary(source: Source, name: str | None) -> Iterator[tuple[BinaryIO, _InputState]]:
    """Open a path (plain or gzip, told apart by the magic bytes) or wrap bytes; yield (file, state)."""
    with contextlib.ExitStack() as stack:
        if isinstance(source, bytes | bytearray | memoryview):
            state = _InputState(name or "<bytes>")
            raw: BinaryIO = io.BytesIO(source)
        elif isinstance(source, str | Path):
            path = Path(source)
            state = _InputState(name or str(path))
            if not path.is_file():
                raise FrameReadError(f"{state.label}: no such file")
            raw = stack.enter_context(open(path, "rb"))
        else:
            raise TypeError(f"source must be a path or bytes, not {type(source).__name__}")
        magic = raw.read(2)
        raw.seek(0)
        if magic == _GZIP_MAGIC:
            raw = _Gunzip(raw, state)  # type: ignore[assignment]
        yield raw, state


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


def _read_chunks(fobj: BinaryIO, state: _InputState, chunk_bytes: int | None = None,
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


def _iter_chunks(fobj: BinaryIO, state: _InputState, chunk_bytes: int | None = None) -> Iterator[_Chunk]:
    """Sequential runs of whole lines with their boundaries and 1-based line numbers."""
    next_line = 1
    for chunk in _read_chunks(fobj, state, chunk_bytes):
        chunk.split().first_line = next_line
        next_line += chunk.lines
        yield chunk


def _rows(buf: np.ndarray, pos: np.ndarray, width: int) -> np.ndarray:
    """`width` bytes starting at each position, as an (n, width) uint8 array (one gather).

    The buffer is seen as overlapping `width`-byte records (a void dtype, stride 1) and the records are
    gathered: a one-dimensional gather of fixed-size items, which numpy runs without the GIL. The same
    gather over an (n, width) strided uint8 view holds the GIL, so the parsing threads would queue on it
    (measured: 2.6x slower on one thread, no gain at all from a second).
    """
    if buf.ndim != 1 or not buf.flags.c_contiguous:
        view = as_strided(buf, shape=(buf.shape[0] - width + 1, width), strides=(1, 1), writeable=False)
        return view[pos]
    records = np.ndarray((buf.shape[0] - width + 1,), dtype=np.dtype((np.void, width)), buffer=buf, strides=(1,))
    return records[pos].view(np.uint8).reshape(-1, width)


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


def _example(raw: bytes) -> str:
    return raw.decode("utf-8", errors="replace").rstrip("\r\n")


def _read_lines(source: Source, name: str | None, wanted: list[int]) -> dict[int, str]:
    """The text of a few lines by number (second pass, for report examples that were not kept)."""
    out: dict[int, str] = {}
    todo = sorted(set(wanted))
    with _open_binary(source, name) as (fobj, state):
        for chunk in _iter_chunks(fobj, state):
            n = chunk.line_start.shape[0]
            for w in [w for w in todo if chunk.first_line <= w < chunk.first_line + n]:
                i = w - chunk.first_line
                out[w] = _example(chunk.buf[chunk.line_start[i] : chunk.line_end[i]].tobytes())
            if todo and todo[-1] < chunk.first_line + n:
                break
    return out


# ------------------------------------------------------------------------------- log: numpy fast path
#
# A "template" is the header layout of one line: the widths of the seconds and fraction digits,
# the spaces before the interface name (candump pads names with "%*s") and the name itself, e.g.
# ``(1600000000.123456) can0 `` -> (10, 6, 1, b"can0"). Within a template every field sits at a
# fixed offset from the line start, so one fixed-width gather per line fetches the whole header and
# each check or conversion is one vector operation over a column. A chunk is parsed in a few
# template passes (real logs have one or two layouts); what no template matches goes to the
# tolerant regex path.

_MAX_TEMPLATES = 8
# interface names: printable ASCII without space, '#', '(' and ')'
_TEMPLATE_RE = re.compile(rb"\((\d{1,10})\.(\d{1,9})\)( {1,16})([\x21\x22\x24-\x27\x2a-\x7e]{1,16}) ")
_U64 = np.uint64
_ASCII0 = _U64(0x3030303030303030)
_DIGIT_TEST = _U64(0x7676767676767676)
_HIGH_BITS = _U64(0x8080808080808080)


def _pair_table() -> np.ndarray:
    """65536-entry table: two ASCII hex digits (as a little-endian uint16) -> byte value, 0xFFFF if not hex."""
    val = np.full(256, 0xFFFF, np.uint32)
    for i, c in enumerate(b"0123456789abcdef"):
        val[c] = i
        val[ord(chr(c).upper())] = i
    hi = val[np.arange(65536) & 0xFF]
    lo = val[np.arange(65536) >> 8]
    table = (hi << 4) | lo
    table[(hi > 15) | (lo > 15)] = 0xFFFF
    return table.astype(np.uint16)


_HEXPAIR = _pair_table()
# per count 0..8 of hex pairs to keep: the two uint64 masks over 8 uint16 pair values
_PAIR_KEEP = np.array([[(1 << (16 * min(k, 4))) - 1, (1 << (16 * max(k - 4, 0))) - 1] for k in range(9)], np.uint64)


def _hex_pairs(chars: np.ndarray) -> np.ndarray:
    """(n, 2k) ASCII hex chars -> (n, k) uint16 byte values (0xFFFF where a pair is not hex)."""
    return np.take(_HEXPAIR, np.ascontiguousarray(chars).view(np.uint16))


def _swar_digits(lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each uint64 lane holds 8 ASCII digits (first = most significant): (values, lane has a non-digit).

    Byte-parallel ("SWAR") conversion: three multiply-shift-mask steps turn 8 digits into a number.
    """
    t = lanes ^ _ASCII0
    bad = t + _DIGIT_TEST
    bad |= t
    bad &= _HIGH_BITS
    v = t * _U64(10)
    t >>= _U64(8)
    v += t
    v &= _U64(0x00FF00FF00FF00FF)
    t = v >> _U64(16)
    v *= _U64(100)
    v += t
    v &= _U64(0x0000FFFF0000FFFF)
    t = v >> _U64(32)
    v *= _U64(10000)
    v += t
    v &= _U64(0xFFFFFFFF)
    return v, bad


def _template_time(rows: np.ndarray, ws: int, wf: int) -> tuple[np.ndarray, np.ndarray]:
    """t_ns and validity from the digit columns of a header gather (integer arithmetic, exact)."""
    m = rows.shape[0]
    width = 16 if wf <= 6 else 24  # 10 second digits + 6 (or 9) fraction digits, zero-padded
    digits = np.full((m, width), 48, np.uint8)
    digits[:, 10 - ws : 10] = rows[:, 1 : 1 + ws]
    digits[:, 10 : 10 + wf] = rows[:, 2 + ws : 2 + ws + wf]
    v, bad = _swar_digits(digits.view(np.uint64))
    anybad = bad[:, 0] | bad[:, 1]
    if width == 24:
        anybad |= bad[:, 2]
    hi, mid = v[:, 0], v[:, 1]
    sec = hi * _U64(100)
    sec += mid // _U64(1_000_000)
    ok = (anybad == 0) & (sec <= _U64(_MAX_SEC))
    if width == 16:  # the 16 digits are sec * 1e6 + microseconds
        t = hi * _U64(100_000_000)
        t += mid
        t *= _U64(1000)
    else:  # 19 significant digits: sec * 1e9 + ns, then 5 padding zeros
        t = hi * _U64(100_000_000_000)
        t += mid * _U64(1000)
        t += v[:, 2] // _U64(100_000)
    t[~ok] = 0
    return t.view(np.int64), ok


def _as_u64_keys(chars: np.ndarray) -> np.ndarray:
    """(n, L<=16) bytes -> (n, 2) uint64 keys, zero-padded (names hold no zero bytes, so keys are unique)."""
    keys = np.zeros((chars.shape[0], 16), np.uint8)
    keys[:, : chars.shape[1]] = chars
    return keys.view(np.uint64)


@dataclass
class _PassResult:
    """Lines of one template pass that parsed (indices into the chunk) and their fields."""

    idx: np.ndarray
    kind: np.ndarray  # 0 frame, 1 remote, 2 error
    t_ns: np.ndarray
    can_id: np.ndarray
    extended: np.ndarray
    fd: np.ndarray
    nbytes: np.ndarray
    data_start: np.ndarray
    tx: np.ndarray
    bus_code: np.ndarray
    bus_names: list[str]


def _group_keys(keys: np.ndarray, few: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Codes 0..k-1 and the k distinct rows of a [n, 2] uint64 key array (interface names).

    A log has a handful of interfaces: one vectorised equality pass per distinct name is several times
    faster than np.unique(axis=0)'s sort; past `few` names it falls back to np.unique for the rest.
    """
    codes = np.empty(len(keys), np.int32)
    left = np.arange(len(keys))
    uniq: list[np.ndarray] = []
    while left.size and len(uniq) < few:
        k = keys[left[0]]
        eq = (keys[left, 0] == k[0]) & (keys[left, 1] == k[1])
        codes[left[eq]] = len(uniq)
        uniq.append(k)
        left = left[~eq]
    if left.size:
        rest, inv = np.unique(keys[left], axis=0, return_inverse=True)
        codes[left] = inv.ravel().astype(np.int32) + len(uniq)
        uniq.extend(rest)
    return codes, np.array(uniq, dtype=keys.dtype).reshape(-1, 2)


def _decimal_pair_table() -> np.ndarray:
    """65536-entry table: two ASCII decimal digits (as a little-endian uint16) -> 0..99, 0xFFFF if not digits."""
    idx = np.arange(65536)
    d0, d1 = (idx & 0xFF) - 48, (idx >> 8) - 48
    ok = (d0 >= 0) & (d0 <= 9) & (d1 >= 0) & (d1 <= 9)
    return np.where(ok, d0 * 10 + d1, 0xFFFF).astype(np.uint16)


_DECPAIR = _decimal_pair_table()


def _time_10_6(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """t_ns and validity for candump's own ``(%010lu.%06lu)`` layout, read as 64-bit lanes in place.

    Seconds: digits 1..8 as one SWAR lane, then digits 9..10 by table; microseconds: bytes 11..18
    (``.dddddd)``) as one lane with the '.' and ')' (checked by the header test) counted as '0'.
    """
    lane_a = rows[:, 1:9].view("<u8")[:, 0]
    if lane_a.shape[0] and bool((lane_a == lane_a[0]).all()):  # the top 8 digits change every 100 s
        v, b = _swar_digits(lane_a[:1].copy())
        sec8, bad_a = v[0], b[0]
    else:
        sec8, bad_a = _swar_digits(lane_a)
    lane = rows[:, 11:19].view("<u8")[:, 0] & _U64(0x00FFFFFFFFFFFF00)
    lane |= _U64(0x3000000000000030)
    us10, bad_b = _swar_digits(lane)  # microseconds x 10
    d2 = np.take(_DECPAIR, rows[:, 9:11].view("<u2")[:, 0])
    sec = d2.astype(_U64)
    sec += sec8 * _U64(100)
    ok = ((bad_b | bad_a) == 0) & (d2 != 0xFFFF) & (sec <= _U64(_MAX_SEC))
    t = sec * _U64(_NS)
    t += us10 * _U64(100)
    t[~ok] = 0
    return t.view(np.int64), ok


def _name_groups(keys: np.ndarray, length: int) -> tuple[np.ndarray, list[bytes]]:
    """Codes and distinct names of interface-name keys ([n, 2] uint64, zero-padded `length` bytes)."""
    codes, uniq = _group_keys(keys)
    return codes, [k.view(np.uint8).tobytes()[:length] for k in uniq]


def _valid_name(name: bytes) -> bool:
    """An interface name candump can print: printable ASCII without space, '#', '(' and ')'."""
    return all(32 < b < 127 and b not in (35, 40, 41) for b in name)


def _template_pass(
    buf: np.ndarray, idx: np.ndarray, s: np.ndarray, e: np.ndarray, ws: int, wf: int, pad: int, iface: bytes
):
    """Parse the lines [s, e) (e = their '\\n') that follow the template; return (result, matched mask).

    `pad` is the number of spaces before the interface name (candump right-aligns names with "%*s").
    Most lines are plain classic frames (hex payload, no CR, direction or len8 suffix): those take a
    short path; the others (CAN FD, remote ``R``, `` T``/`` R``, ``\\r``, ``_<dlc>``) the full checks.
    """
    L = len(iface)
    name_at = 3 + ws + wf + pad
    c = name_at + L + 1  # offset of the CAN id
    length = e - s
    rows = _rows(buf, s, c + 10)
    ok = length >= c + 4
    checks = [(0, 40), (1 + ws, 46), (2 + ws + wf, 41), (c - 1, 32)]
    checks += [(3 + ws + wf + k, 32) for k in range(pad)]
    for off, ch in checks:
        ok &= rows[:, off] == ch
    std = rows[:, c + 3] == 35
    ext = ~std & (rows[:, c + 8] == 35) & (length >= c + 9)
    ok &= std | ext
    t_ns, t_ok = _time_10_6(rows) if (ws, wf) == (10, 6) else _template_time(rows, ws, wf)
    ok &= t_ok

    # interface: compare with the template's name; lines with another name of the same length get codes
    if L <= 8:
        key = rows[:, name_at : name_at + 8].view("<u8")[:, 0]
        if L < 8:
            key = key & _U64((1 << (8 * L)) - 1)
        tkey = int.from_bytes(iface, "little")
        other = key != _U64(tkey)
    else:
        keys2 = _as_u64_keys(rows[:, name_at : name_at + L])
        tkey2 = _as_u64_keys(np.frombuffer(iface, np.uint8)[None, :])[0]
        other = (keys2[:, 0] != tkey2[0]) | (keys2[:, 1] != tkey2[1])
    m = s.shape[0]
    bus_code = np.zeros(m, np.int32)
    names = [iface.decode("utf-8", "replace")]
    oi = np.flatnonzero(other & ok)
    if oi.size:
        if L <= 8:
            okeys = np.zeros((oi.size, 2), _U64)
            okeys[:, 0] = key[oi]
        else:
            okeys = keys2[oi]
        codes, uniq = _name_groups(okeys, L)
        valid = np.array([_valid_name(u) for u in uniq])
        number = np.cumsum(valid).astype(np.int32)  # 1-based code among the valid names
        ok[oi] &= valid[codes]
        bus_code[oi] = number[codes]
        names += [u.decode("utf-8", "replace") for u, v in zip(uniq, valid, strict=True) if v]

    # CAN id: 3 digits (standard) or 8 (extended, flags in the top bits)
    w3 = rows[:, c - 1 : c + 3].view("<u4")[:, 0] & np.uint32(0xFFFFFF00)  # " XYZ" -> "0XYZ"
    w3 |= np.uint32(0x30)
    p3 = np.take(_HEXPAIR, w3.view(np.uint16)).reshape(m, 2)
    std_ok = ((p3.view(np.uint32)[:, 0] & 0xFF00FF00) == 0) & (p3[:, 0] <= 7)  # standard ids are 11 bits
    raw_id = (p3[:, 0].astype(np.uint32) << 8) | p3[:, 1]
    if ext.any():
        id8 = _hex_pairs(rows[:, c : c + 8])
        ok8 = (id8.view(np.uint64)[:, 0] & _U64(0xFF00FF00FF00FF00)) == 0
        id8 = id8.astype(np.uint32)
        raw_id = np.where(std, raw_id, (id8[:, 0] << 24) | (id8[:, 1] << 16) | (id8[:, 2] << 8) | id8[:, 3])
        ok &= np.where(std, std_ok, ok8)
    else:
        ok &= std_ok
    error = ext & ((raw_id & CAN_ERR_FLAG) != 0)

    # payload: [##<flags>] hex [_<dlc>] or R[<len>], then an optional " R"/" T" and "\r"
    ds = s + (c + 4) + 5 * ext
    first = np.where(ext, rows[:, c + 9], rows[:, c + 4])  # buf[ds]
    simple = (_HEXVAL[buf[e - 1]] < 16) & (_HEXVAL[first] < 16) & (buf[e - 2] != 95)
    de = e.copy()
    is_fd = np.zeros(m, bool)
    rtr_text = np.zeros(m, bool)
    has_dir = np.zeros(m, bool)
    tail = np.zeros(m, np.uint8)
    odd = np.flatnonzero(~simple & ok) if not simple.all() else np.zeros(0, np.intp)
    if odd.size:
        so_e, so_ds = e[odd], ds[odd]
        cend = so_e - (buf[so_e - 1] == 13)
        tl = buf[cend - 1] | 32
        hd = (buf[cend - 2] == 32) & ((tl == 114) | (tl == 116)) & (cend - 2 >= so_ds)
        d_end = cend - 2 * hd
        fd = (buf[so_ds] == 35) & (so_ds < d_end)
        okk = ~fd | ((_HEXVAL[buf[so_ds + 1]] < 16) & (so_ds + 2 <= d_end))
        so_ds = so_ds + 2 * fd
        plen = d_end - so_ds
        rt = ~fd & (plen >= 1) & ((buf[so_ds] | 32) == 114)
        okk &= ~rt | (plen == 1) | ((plen == 2) & (buf[so_ds + 1] - np.uint8(48) <= 8))
        ok[odd] &= okk
        de[odd], ds[odd], is_fd[odd], rtr_text[odd], has_dir[odd], tail[odd] = d_end, so_ds, fd, rt, hd, tl
    plen = de - ds
    remote = rtr_text | (ext & ~error & ((raw_id & CAN_RTR_FLAG) != 0))
    hex_len = plen
    if odd.size:  # the len8_dlc suffix "_<dlc>" (never on a simple line)
        d_end = de[odd]
        len8 = ~is_fd[odd] & ~remote[odd] & (plen[odd] == 18) & (buf[d_end - 2] == 95) & (_HEXVAL[buf[d_end - 1]] < 16)
        hex_len = plen.copy()
        hex_len[odd] -= 2 * len8
    nbytes = hex_len // 2
    ok &= remote | error | ((hex_len % 2 == 0) & (nbytes <= np.where(is_fd, 64, 8)))

    sel = slice(None) if ok.all() else np.flatnonzero(ok)
    kind = np.where(error[sel], 2, np.where(remote[sel], 1, 0)).astype(np.int8)
    res = _PassResult(
        idx=idx[sel],
        kind=kind,
        t_ns=t_ns[sel],
        can_id=np.where(ext[sel], raw_id[sel] & CAN_EFF_MASK, raw_id[sel]).astype(np.uint32),
        extended=ext[sel],
        fd=is_fd[sel],
        nbytes=nbytes[sel].astype(np.uint8),
        data_start=ds[sel],
        tx=has_dir[sel] & (tail[sel] == 116),
        bus_code=bus_code[sel],
        bus_names=names,
    )
    return res, ok


def _find_template(buf: np.ndarray, s: np.ndarray, e: np.ndarray, probe: int = 8):
    """Header layout of the first of the next `probe` lines that has one, and the lines without one."""
    hopeless = []
    for k in range(min(probe, s.shape[0])):
        m = _TEMPLATE_RE.match(buf[s[k] : e[k]].tobytes())
        if m:
            return (len(m.group(1)), len(m.group(2)), len(m.group(3)), m.group(4)), np.array(
                hopeless, np.int64
            )
        hopeless.append(k)
    return None, np.array(hopeless, np.int64)


def _decode_payloads(buf: np.ndarray, start: np.ndarray, nbytes: np.ndarray):
    """Decode each line's hex payload straight into Arrow binary-view slots.

    Returns (views, long_data, bad): `views` is (n, 16) uint8, one Arrow BinaryView per frame
    (length, then up to 12 bytes inline; longer payloads keep a 4-byte prefix and an offset into
    `long_data`), and `bad` flags lines whose payload is not hex. Works in blocks of 8 bytes (16 hex
    chars): one fixed-width gather and one table lookup per block, so a classic frame costs one block.
    """
    n = start.shape[0]
    nblk = (nbytes.astype(np.int64) + 7) // 8
    if n == 0 or int(nblk.max(initial=0)) == 0:
        views = np.zeros((n, 16), np.uint8)
        views[:, :4] = nbytes.astype("<i4").view(np.uint8).reshape(n, 4)
        return views, np.zeros(0, np.uint8), np.zeros(n, bool)
    single = int(nblk.max()) == 1
    if single:
        blk_pos = start
        remaining = nbytes.astype(np.intp)
    else:
        blk_line = np.repeat(np.arange(n), nblk)
        k = np.arange(blk_line.shape[0]) - (np.cumsum(nblk) - nblk)[blk_line]
        blk_pos = start[blk_line] + 16 * k
        remaining = np.minimum(nbytes[blk_line].astype(np.intp) - 8 * k, 8)
    vals = _hex_pairs(_rows(buf, blk_pos, 16))  # (blocks, 8) byte values, 0xFFxx where not hex
    pairs = vals.view(_U64)  # four values per word
    pairs &= np.take(_PAIR_KEEP, remaining, axis=0)  # drop the characters past each payload's end
    bad_blk = ((pairs[:, 0] | pairs[:, 1]) & _U64(0xFF00FF00FF00FF00)) != 0
    bytes8 = vals.astype(np.uint8)
    if single:  # every payload fits inline (<= 8 bytes): view = length, bytes 0..3 | bytes 4..7, 0
        word = bytes8.view(_U64)[:, 0]
        out = np.empty((n, 2), _U64)
        np.left_shift(word, _U64(32), out=out[:, 0])
        out[:, 0] |= nbytes.astype(_U64)
        np.right_shift(word, _U64(32), out=out[:, 1])
        bad = bad_blk
        if bad.any():
            out[bad] = 0
        return out.view(np.uint8).reshape(n, 16), np.zeros(0, np.uint8), bad
    mask = np.arange(8)[None, :] < remaining[:, None]
    views = np.zeros((n, 16), np.uint8)
    views[:, :4] = nbytes.astype("<i4").view(np.uint8).reshape(n, 4)
    bad = np.zeros(n, bool)
    bad[blk_line[bad_blk]] = True
    flat = bytes8[mask]  # all payloads concatenated
    off = np.cumsum(nbytes.astype(np.int64)) - nbytes
    padded = np.concatenate([flat, np.zeros(16, np.uint8)])
    inline = nbytes <= 12
    il = np.flatnonzero(inline)
    head = padded[off[il, None] + np.arange(12)[None, :]]
    head[np.arange(12)[None, :] >= nbytes[il, None].astype(np.int64)] = 0
    views[il, 4:16] = head
    lg = np.flatnonzero(~inline)
    views[lg, 4:8] = padded[off[lg, None] + np.arange(4)[None, :]]
    views[lg, 12:16] = off[lg].astype("<i4").view(np.uint8).reshape(-1, 4)  # buffer index (8:12) set later
    return views, flat, bad


@dataclass
class _Parsed:
    """Frames parsed from one chunk, in line order, plus what was counted instead of kept."""

    line: np.ndarray
    t_ns: np.ndarray
    bus_code: np.ndarray
    bus_names: list[str]
    can_id: np.ndarray
    extended: np.ndarray
    fd: np.ndarray
    dlc: np.ndarray
    views: np.ndarray  # (n, 16) Arrow binary views of the payloads
    long_data: np.ndarray  # bytes the views of payloads > 12 bytes point into
    remote: int = 0
    error: int = 0
    tx: int = 0
    residual: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    grouped: GroupedFrames | None = None


def _parse_log_fast(chunk: _Chunk) -> _Parsed:
    """Parse every canonical candump log line of a chunk; lines it cannot vouch for become residual."""
    buf = chunk.buf
    starts, ends = chunk.line_start, chunk.line_end
    length = ends - starts
    blank = length == 0
    one = np.flatnonzero(length == 1)
    if one.size:
        blank[one] = buf[ends[one] - 1] == 13
    todo = np.flatnonzero(~blank) if blank.any() else np.arange(length.shape[0])
    residual = [np.zeros(0, np.int64)]
    passes: list[_PassResult] = []
    for _ in range(_MAX_TEMPLATES):
        if todo.size == 0:
            break
        everything = todo.size == starts.size  # todo is every line: no gathers needed
        s_todo, e_todo = (starts, ends) if everything else (starts[todo], ends[todo])
        tmpl, hopeless = _find_template(buf, s_todo, e_todo)
        if hopeless.size:
            residual.append(todo[hopeless])
            todo = np.delete(todo, hopeless)
            s_todo, e_todo = starts[todo], ends[todo]
        if tmpl is None:
            break
        res, ok = _template_pass(buf, todo, s_todo, e_todo, *tmpl)
        if not ok[0]:  # the template's own line failed a later check: set it aside so passes progress
            ok[0] = True
            residual.append(todo[:1])
        passes.append(res)
        todo = todo[~ok]
    residual.append(todo)

    # merge passes in line order
    names: dict[str, int] = {}
    fields: dict[str, np.ndarray] = {}
    attrs = ("idx", "kind", "t_ns", "can_id", "extended", "fd", "nbytes", "data_start", "tx")
    codes = []
    for p in passes:
        remap = np.array([names.setdefault(nm, len(names)) for nm in p.bus_names], np.int32)
        codes.append(remap[p.bus_code])
    if len(passes) == 1:
        fields = {a: getattr(passes[0], a) for a in attrs}
        fields["bus_code"] = codes[0]
    else:
        for a in attrs:
            fields[a] = np.concatenate([getattr(p, a) for p in passes]) if passes else np.zeros(0, np.int64)
        fields["bus_code"] = np.concatenate(codes) if codes else np.zeros(0, np.int32)
        order = np.argsort(fields["idx"], kind="stable")
        fields = {k: v[order] for k, v in fields.items()}
    kind = fields["kind"]
    keep = slice(None) if not kind.any() else np.flatnonzero(kind == 0)
    views, long_data, bad_hex = _decode_payloads(buf, fields["data_start"][keep], fields["nbytes"][keep])
    if bad_hex.any():  # rare: those lines go to the tolerant path (which will count them as bad)
        keep = np.flatnonzero(kind == 0)
        residual.append(fields["idx"][keep[bad_hex]])
        keep = keep[~bad_hex]
        views, long_data, _ = _decode_payloads(buf, fields["data_start"][keep], fields["nbytes"][keep])
    res_idx = np.concatenate(residual)
    res_idx.sort()
    return _Parsed(
        line=fields["idx"][keep] + chunk.first_line,
        t_ns=fields["t_ns"][keep],
        bus_code=fields["bus_code"][keep],
        bus_names=list(names),
        can_id=fields["can_id"][keep],
        extended=fields["extended"][keep].astype(bool, copy=False),
        fd=fields["fd"][keep].astype(bool, copy=False),
        dlc=fields["nbytes"][keep].astype(np.uint8, copy=False),
        views=views,
        long_data=long_data,
        remote=int((kind == 1).sum()),
        error=int((kind == 2).sum()),
        tx=int(fields["tx"][keep].sum()),
        residual=res_idx,
    )


# ------------------------------------------------------------------------------ log: tolerant path

_LOG_LINE_RE = (
    r"^\s*\(\s*(?P<sec>\d{1,19})(?:\.(?P<frac>\d*))?\s*\)\s+(?P<bus>\S+)\s+"
    r"(?P<id>[0-9A-Fa-f]{1,8})#(?P<payload>\S*?)(?:\s+(?P<dir>[RrTt]))?\s*$"
)
_DROPCOUNT_RE = r"^\s*DROPCOUNT: dropped (\d+) CAN frame"
_HEX_DIGIT = r"^[0-9A-Fa-f]$"


def _time_exprs(sec_col: str, frac_col: str) -> tuple[pl.Expr, pl.Expr]:
    """(t_ns, valid) from decimal seconds text and fraction text, with integer arithmetic only."""
    sec = pl.col(sec_col).cast(pl.Int64, strict=False)
    frac = pl.col(frac_col).fill_null("").str.slice(0, 9).str.pad_end(9, "0").cast(pl.Int64, strict=False)
    valid = sec.is_not_null() & (sec <= _MAX_SEC) & frac.is_not_null()
    return sec * _NS + frac, valid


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


# ------------------------------------------------------------------------------ shared assembly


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
        """Fill in totals and notes: from the whole table `df`, or (df None) from counts kept while streaming."""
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
            r.notes.append(f"{behind} frames have a timestamp earlier than the frame before them (file order kept)")
        return r


def _count_behind(t: np.ndarray, before: int | None = None) -> int:
    """How many timestamps are smaller than the one before them (`before`: the last one of the previous chunk)."""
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


def _gzip_note(state: _InputState, report: ParseReport) -> None:
    if state.total_bytes == 0:
        report.notes.append("empty input")
    if state.gzip_problem:
        report.notes.append(f"gzip stream is {state.gzip_problem}: everything before that point was read")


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
        return getattr(parts[0], attr) if len(parts) == 1 else np.concatenate([getattr(p, attr) for p in parts])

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


# ------------------------------------------------------------------------------ grouped hand-off


@dataclass
class GroupedFrames:
    """The frames of one stretch of a log sorted by key (bus, id, extended): group g is rows
    ``bounds[g]:bounds[g+1]`` of every array, its frames in file order. What FrameDecoder.decode_grouped
    takes: the frames reach the decoder without a frames table or a string group-by in between.

    `first` holds each group's first line number; payloads are either the first 8 bytes as one
    little-endian word (`views`, [n] uint64, when every payload has <= 8 bytes: classic CAN), or inline
    Arrow binary views (`views`, [n, 2] uint64, <= 12 bytes), or a zero-padded byte matrix (`mat`).
    """

    keys: list[tuple[str, int, bool]]
    first: np.ndarray
    bounds: np.ndarray
    line: np.ndarray
    t_ns: np.ndarray
    lens: np.ndarray
    views: np.ndarray | None
    mat: np.ndarray | None

    def shift_lines(self, offset: int) -> None:
        """Make chunk-relative line numbers file-global."""
        self.line = self.line + offset
        self.first = self.first + offset


def _byte_matrix(flat: np.ndarray, starts: np.ndarray, lens: np.ndarray, width: int) -> np.ndarray:
    """[n, width] uint8: the bytes flat[starts[i] : starts[i] + lens[i]] of each row, zero-padded."""
    cols = np.arange(width, dtype=np.int64)
    ok = cols[None, :] < lens[:, None]
    idx = np.where(ok, starts[:, None] + cols, 0)
    return np.where(ok, flat[idx] if flat.size else np.uint8(0), np.uint8(0)).astype(np.uint8)


def _views_payloads(views16: np.ndarray, long_data: np.ndarray, lens: np.ndarray, width: int) -> np.ndarray:
    """[n, width] payload bytes of parser views: inline bytes, or `long_data` at the view's offset."""
    n = views16.shape[0]
    rows16 = np.arange(n, dtype=np.int64) * 16 + 4
    inline = lens <= 12
    starts = np.where(inline, rows16, 0)
    mat = _byte_matrix(views16.reshape(-1), starts, np.where(inline, lens, 0), width)
    lg = np.flatnonzero(~inline)
    if lg.size:
        off = np.ascontiguousarray(views16[lg, 12:16]).view("<i4")[:, 0].astype(np.int64)
        mat[lg] = _byte_matrix(long_data, off, lens[lg], width)
    return mat


def _group_frames(line: np.ndarray, t_ns: np.ndarray, bus_code: np.ndarray, names: list[str], can_id: np.ndarray,
                  extended: np.ndarray, lens: np.ndarray, views: np.ndarray | None, mat: np.ndarray | None
                  ) -> GroupedFrames:
    """Sort frames by (bus, extended, id) key, stably, so each key's frames are contiguous in file order.

    Standard ids get dense codes by table lookup over bus x 2048 and the sort is numpy's radix sort
    (counting, O(n)); extended ids (29 bits) fall back to np.unique.
    """
    nb = max(1, len(names))
    code64 = bus_code.astype(np.int64) * 2048 + can_id.astype(np.int64)
    if extended.any():
        ext_key = nb * 2048 + bus_code.astype(np.int64) * (1 << 29) + can_id.astype(np.int64)
        code64 = np.where(extended, ext_key, code64)
        uniq, code = np.unique(code64, return_inverse=True)
        code = code.ravel()
    else:
        present = np.zeros(nb * 2048, bool)
        present[code64] = True
        uniq = np.flatnonzero(present)
        lut = np.cumsum(present) - 1
        code = lut[code64]
    ngroups = uniq.shape[0]
    order = np.argsort(code.astype(np.uint16) if ngroups <= 65535 else code, kind="stable")
    counts = np.bincount(code, minlength=ngroups)
    bounds = np.zeros(ngroups + 1, np.int64)
    np.cumsum(counts, out=bounds[1:])
    keys: list[tuple[str, int, bool]] = []
    for k in uniq.tolist():
        if k < nb * 2048:
            keys.append((names[k // 2048], k % 2048, False))
        else:
            k -= nb * 2048
            keys.append((names[k >> 29], k & ((1 << 29) - 1), True))
    line_o = line[order]
    return GroupedFrames(
        keys=keys,
        first=line_o[bounds[:-1]] if ngroups else np.zeros(0, np.int64),
        bounds=bounds,
        line=line_o,
        t_ns=t_ns[order],
        lens=lens[order],
        views=None if views is None else np.take(views, order, axis=0),
        mat=None if mat is None else np.take(mat, order, axis=0),
    )


def _group_parsed(p: _Parsed) -> GroupedFrames:
    """Group the frames of one parsed chunk (worker side; line numbers relative to the chunk)."""
    lens = p.dlc  # uint8
    longest = int(lens.max()) if lens.size else 0
    if longest <= 8:  # classic CAN: the payload bytes as one word (half the memory of a view)
        v = p.views.view(np.uint64).reshape(-1, 2)
        word = v[:, 0] >> _U64(32)
        word |= v[:, 1] << _U64(32)
        views, mat = word, None
    elif longest <= 12:
        views, mat = p.views.view(np.uint64).reshape(-1, 2), None
    else:
        views, mat = None, _views_payloads(p.views, p.long_data, lens, int(lens.max()))
    return _group_frames(p.line, p.t_ns, p.bus_code, p.bus_names, p.can_id, p.extended, lens, views, mat)


def _group_with_slow(p: _Parsed, slow: pl.DataFrame) -> tuple[GroupedFrames, np.ndarray]:
    """Group a chunk's fast-path frames together with its tolerant-path frames (`slow`, with `line`).

    Returns the groups and the chunk's timestamps in file order (for the back-in-time counts)."""
    names = list(p.bus_names)
    index = {nm: i for i, nm in enumerate(names)}
    slow_names = slow["bus"].to_list()
    for nm in dict.fromkeys(slow_names):
        index.setdefault(nm, len(index))
    names = list(index)
    slow_code = np.array([index[nm] for nm in slow_names], np.int32)
    data = slow["data"].to_arrow()
    if isinstance(data, pa.ChunkedArray):
        data = pa.concat_arrays(data.chunks) if data.num_chunks != 1 else data.chunk(0)
    bufs = data.buffers()
    offs = np.frombuffer(bufs[1], np.int64, count=len(data) + 1, offset=8 * data.offset)
    flat = np.frombuffer(bufs[2], np.uint8) if bufs[2] is not None else np.zeros(0, np.uint8)
    slow_lens = np.diff(offs).astype(np.int64)
    fast_lens = p.dlc.astype(np.int64)
    lens = np.concatenate([fast_lens, slow_lens])
    width = max(1, int(lens.max(initial=0)))
    mat = np.zeros((lens.shape[0], width), np.uint8)
    mat[: fast_lens.shape[0]] = _views_payloads(p.views, p.long_data, fast_lens, width)
    mat[fast_lens.shape[0] :] = _byte_matrix(flat, offs[:-1], slow_lens, width)
    line = np.concatenate([p.line, slow["line"].to_numpy().astype(np.int64)])
    order = np.argsort(line, kind="stable")
    t = np.concatenate([p.t_ns, slow["t_ns"].to_numpy().astype(np.int64)])[order]
    g = _group_frames(
        line[order], t, np.concatenate([p.bus_code, slow_code])[order], names,
        np.concatenate([p.can_id, slow["id"].to_numpy().astype(np.uint32)])[order],
        np.concatenate([p.extended, slow["extended"].to_numpy().astype(bool)])[order],
        lens[order], None, mat[order],
    )
    return g, t


# ------------------------------------------------------------------------------------- log reader

_READ_WORKERS = max(1, min(4, os.cpu_count() or 1))


def _parse_chunk(chunk: _Chunk, grouped: bool = False) -> _Parsed:
    """Worker: split a chunk into lines and parse it (line numbers relative to the chunk, 0-based),
    and with `grouped` also group its frames by key while they are still in cache."""
    parsed = _parse_log_fast(chunk.split())
    if grouped:
        parsed.grouped = _group_parsed(parsed)
    return parsed


def _parsed_chunks(fobj: BinaryIO, state: _InputState, workers: int = _READ_WORKERS, grouped: bool = False
                   ) -> Iterator[tuple[_Chunk, _Parsed]]:
    """(chunk, parse) in file order with 1-based file line numbers; parsed `workers` at a time in threads.

    numpy releases the GIL inside its array operations, so parallel chunks use several cores. A pool
    is started only once a second chunk exists (small inputs stay single-threaded). A chunk's buffer is
    reused once the next item is requested: consumers copy what they keep.
    """
    spare: deque = deque()  # buffers of chunks the consumer is done with
    chunks = _read_chunks(fobj, state, spare=spare)
    first = next(chunks, None)
    if first is None:
        return
    second = next(chunks, None)
    next_line = 1

    def numbered(chunk: _Chunk, parsed: _Parsed) -> tuple[_Chunk, _Parsed]:
        nonlocal next_line
        chunk.first_line = next_line
        parsed.line = parsed.line + next_line
        if parsed.grouped is not None:
            parsed.grouped.shift_lines(next_line)
        next_line += chunk.lines
        return chunk, parsed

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
        self.report = ParseReport(source=name or (str(source) if isinstance(source, str | Path) else "<bytes>"))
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

        with _open_binary(self._source, self._name) as (fobj, state):
            report = self.report = ParseReport(source=state.label)
            tally = _Tally(report)
            fast: list[_Parsed] = []
            slow: list[pl.DataFrame] = []
            parts: list[GroupedFrames] = []
            held = 0
            for chunk, parsed in _parsed_chunks(fobj, state, grouped=grouped):
                report.remote += parsed.remote
                report.error_frames += parsed.error
                tally.tx += parsed.tx
                found = None
                if parsed.residual.size:
                    found = tally.add_residual(_classify_log_lines(_lines_frame(chunk, parsed.residual)))
                    found = found.select("line", *FRAMES_COLUMNS) if found.height else None
                if grouped:
                    if found is None:
                        part = parsed.grouped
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


# ------------------------------------------------------------------------------------ console reader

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
    with _open_binary(source, name) as (fobj, state):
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
                f"{report.source}: {gap} wall-clock timestamps do not exist in {tz} (skipped by a DST change); "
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


# ------------------------------------------------------------------------------------------ sniffing

_SNIFF_LOG = re.compile(_LOG_LINE_RE)
_SNIFF_CONSOLE = re.compile(_CONSOLE_RE)


def sniff_candump(head: bytes) -> str | None:
    """Guess the format of a file from its first bytes: "candump" (log), "candump-console" or None."""
    if head[:2] == _GZIP_MAGIC:
        try:
            head = zlib.decompressobj(16 + zlib.MAX_WBITS).decompress(head, 1 << 20)
        except zlib.error:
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
