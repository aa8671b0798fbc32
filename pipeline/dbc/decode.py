"""Decode a frames table into one table per DBC message (Arrow, polars on demand), vectorised, cantools-exact.

Frames are grouped by (bus, id, extended); each message's payloads become a uint8 matrix [n, width] and
every signal is pulled out with uint64 bit arithmetic over whole columns (a Python loop runs per message
and per signal, never per frame). Values equal ``db.decode_message(id, data, decode_choices=False)``
for every frame cantools decodes. `decode_frames` decodes one frames table; `FrameDecoder` decodes a
recording in chunks (frames tables, or frames the candump reader grouped already) with shared message
names, warnings and totals (`DecodeTotals`), messages in parallel threads, each handed to an optional
sink (the Parquet writer) as soon as it is done. Frames cantools refuses are handled like this, and
always counted:

* payload shorter than the DBC length: dropped (cantools raises), or with ``allow_truncated=True`` decoded
  like ``decode_message(..., allow_truncated=True)``: signals not fully inside the payload are null;
* payload longer than the DBC length (DLC mismatch): decoded from the first ``length`` bytes, as
  cantools does;
* multiplexer value that selects no branch (cantools raises): the row is kept, the branch's signals are null;
* message cantools cannot unpack (DBC loaded with strict=False, overlapping or oversize signals): each signal
  is read at its declared bit position (bytes past the payload give null).

This module is long because it is one job, the bit-exact decode path, whose parts (payload matrix, bit
extraction, multiplexing, chunk totals) only make sense together and are tested as one against cantools.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from pipeline.core.startup import arrow_from_numpy, lazy_import, polars_from_arrow_table
from pipeline.dbc.load import EXT_FLAG, BusDbcs, DbcMessage, LoadedDbc, MessageLookup, as_bus_dbcs
from pipeline.dbc.plan import (
    DECIMAL_DIGITS,
    CodecPlan,
    MessagePlan,
    SignalPlan,
)

if TYPE_CHECKING:
    from cantools.database.can import Database

pa = lazy_import("pyarrow")  # on first use: a stage process imports this module before its work

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

_U64 = np.uint64


@dataclass
class MessageCounts:
    """What happened to the frames of one message (see module docstring for the rules)."""

    frames: int = 0
    decoded: int = 0
    short: int = 0
    long: int = 0
    mux_unknown: int = 0
    cantools_undecodable: int = 0

    def to_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class MessageTable:
    """One decoded message: its table (t_ns, bus, one column per signal), plan, DBC and counters.

    `arrow` is the table as the decoder built it (what the Parquet writer takes, no polars involved);
    `df` is the same table as a polars DataFrame, made zero-copy on first use.
    """

    name: str
    plan: MessagePlan
    dbc: LoadedDbc
    arrow: pa.Table
    counts: MessageCounts
    buses: tuple[str, ...] = ()
    _df: pl.DataFrame | None = field(default=None, repr=False, compare=False)

    @property
    def df(self) -> pl.DataFrame:
        if self._df is None:
            self._df = polars_from_arrow_table(self.arrow)
        return self._df


@dataclass
class DecodeResult:
    """Decoded tables per message name, per-message counters, and frames no DBC message matched."""

    messages: dict[str, MessageTable]
    unknown_rows: list[tuple[str, int, bool, int]]  # (bus, id, extended, frames), most frames first
    frames: int
    j1939: bool = False
    allow_truncated: bool = False
    warnings: list[str] = field(default_factory=list)

    @property
    def unknown(self) -> pl.DataFrame:
        """Frames no DBC message matched, per (bus, id, extended): a polars table, most frames first."""
        return _unknown_table(self.unknown_rows)

    @property
    def tables(self) -> dict[str, pl.DataFrame]:
        return {k: m.df for k, m in self.messages.items()}

    @property
    def counts(self) -> dict[str, MessageCounts]:
        return {k: m.counts for k, m in self.messages.items()}

    @property
    def unknown_frames(self) -> int:
        return sum(r[3] for r in self.unknown_rows)

    @property
    def decoded_frames(self) -> int:
        return sum(m.counts.decoded for m in self.messages.values())


def _sorted_unknown(rows: Iterable[tuple[str, int, bool, int]]) -> list[tuple[str, int, bool, int]]:
    """Unknown-id rows (bus, id, extended, frames) ordered by frames (descending), then bus and id."""
    return sorted(rows, key=lambda r: (-r[3], r[0], r[1]))


def _unknown_table(rows: list[tuple[str, int, bool, int]]) -> pl.DataFrame:
    schema = {"bus": pl.String, "id": pl.UInt32, "extended": pl.Boolean, "frames": pl.UInt64}
    return pl.DataFrame(rows, schema=schema, orient="row")


# --------------------------------------------------------------------------------------------- bit extraction


class _Windows:
    """64-bit windows of a payload matrix, read once per (first byte, byte order) and shared by signals.

    The matrix may be a strided view (rows apart, bytes of a row contiguous), e.g. into Arrow views.
    """

    def __init__(self, mat: np.ndarray) -> None:
        self.mat = mat if mat.ndim == 2 and mat.strides[1] == 1 else np.ascontiguousarray(mat)
        self._cache: dict[tuple[int, bool], np.ndarray] = {}

    def get(self, b0: int, big: bool) -> np.ndarray:
        key = (b0, big)
        w = self._cache.get(key)
        if w is None:
            # 8 bytes per row, read as one (possibly unaligned) big/little-endian word,
            # copied to native uint64.
            w = self.mat[:, b0 : b0 + 8].view(">u8" if big else "<u8")[:, 0].astype(_U64)
            self._cache[key] = w
        return w


def extract_raw(s: SignalPlan, win: _Windows) -> np.ndarray:
    """The raw bit field of a signal as uint64 (unsigned, not yet sign-extended) for every row."""
    w = win.get(s.window, s.big_endian)
    n, sh = s.length, s.shift
    if s.big_endian:
        if not s.spans9:
            v = w >> _U64(64 - sh - n)
            return v & _U64((1 << n) - 1) if sh else v
        nxt = win.mat[:, s.window + 8].astype(_U64)
        return ((w << _U64(sh)) | (nxt >> _U64(8 - sh))) >> _U64(64 - n)
    v = w >> _U64(sh) if sh else w
    if s.spans9:
        v = v | (win.mat[:, s.window + 8].astype(_U64) << _U64(64 - sh))
    return v & _U64((1 << n) - 1) if n < 64 else v


def raw_values(s: SignalPlan, bits: np.ndarray) -> np.ndarray:
    """Interpret a raw bit field: float64 for IEEE floats, int64 for signed, uint64 for unsigned."""
    if s.float_bits == 64:
        return bits.view(np.float64)
    if s.float_bits in (16, 32):
        narrow = bits.astype(np.uint32 if s.float_bits == 32 else np.uint16)
        with np.errstate(invalid="ignore"):  # signalling NaNs become quiet NaNs, as in cantools
            return narrow.view(np.float32 if s.float_bits == 32 else np.float16).astype(np.float64)
    if s.signed:
        if s.length == 64:
            return bits.view(np.int64)
        k = _U64(64 - s.length)
        return (bits << k).view(np.int64) >> np.int64(64 - s.length)
    return bits


def _wrap_u64(x: int) -> np.uint64:
    return _U64(x % (1 << 64))


def scale_values(s: SignalPlan, raw: np.ndarray) -> np.ndarray:
    """Apply cantools' conversion exactly: same operation order and types as Python's `raw*scale+offset`.

    Returns int64/uint64/float64, or an object array of Python ints/floats where 64-bit numpy cannot be exact.
    """
    if s.conversion == "identity":
        return raw.view(np.int64) if s.dtype == "Int64" and raw.dtype == _U64 else raw
    if not s.exact_numpy:
        return raw.astype(object) * s.scale + s.offset
    with np.errstate(over="ignore", invalid="ignore"):  # inf/NaN results are what cantools gives too
        return _scale_numpy(s, raw)


def _scale_numpy(s: SignalPlan, raw: np.ndarray) -> np.ndarray:
    if s.conversion == "int_linear":
        # Two's complement arithmetic mod 2**64 is exact whenever the true result fits the output type.
        u = raw.view(_U64) * _wrap_u64(int(s.scale)) + _wrap_u64(int(s.offset))
        return u.view(np.int64) if s.dtype == "Int64" else u
    # float_linear
    if raw.dtype == np.float64:
        return raw * float(s.scale) + float(s.offset)
    if isinstance(s.scale, int):  # Python: int*int is exact, then float(product) + offset
        u = raw.view(_U64) * _wrap_u64(s.scale)
        signed = raw.dtype == np.int64 or s.scale < 0
        prod = u.view(np.int64) if signed else u
        return prod.astype(np.float64) + float(s.offset)
    return raw.astype(np.float64) * s.scale + float(s.offset)


def _mux_numbers(values: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """int(scaled multiplexer value) as cantools computes it, and where it is defined (None: everywhere)."""
    if values.dtype == object:
        out = np.array([int(v) if np.isfinite(float(v)) else 0 for v in values], dtype=object)
        ok = np.array([np.isfinite(float(v)) for v in values], dtype=bool)
        return out, ok
    if values.dtype == np.float64:
        ok = np.isfinite(values)
        return np.trunc(np.where(ok, values, 0.0)), ok
    return values, None


def _isin(keys: np.ndarray, ids: tuple[int, ...]) -> np.ndarray:
    if keys.dtype == np.float64:
        return np.isin(keys, np.array(ids, dtype=np.float64))
    if keys.dtype == np.uint64:
        return np.isin(keys, np.array([i for i in ids if i >= 0], dtype=_U64))
    if keys.dtype == np.int64:
        return np.isin(keys, np.array([i for i in ids if -(2**63) <= i < 2**63], dtype=np.int64))
    wanted = set(ids)
    return np.array([k in wanted for k in keys], dtype=bool)


def _and(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return b
    if b is None:
        return a
    return a & b


class _Presence:
    """Where each signal of a message is decoded, filled in by walking its multiplex tree (_walk)."""

    def __init__(self, n: int, signals: int, values: list[np.ndarray],
                 avail: list[np.ndarray | None]) -> None:
        self.values, self.avail = values, avail
        self.everywhere = np.ones(n, dtype=bool)
        self.present: list[np.ndarray | None] = [None] * signals  # rows where the signal is decoded
        self.full: list[bool] = [False] * signals  # decoded in every row
        self.unknown = np.zeros(n, dtype=bool)
        self.undecodable = np.zeros(n, dtype=bool)


def _walk(node: CodecPlan, reach: np.ndarray | None, st: _Presence) -> None:
    """Mark the rows `reach` (None: all) of the node's signals as present and recurse into its muxes.

    A module-level function, not a closure: a recursive closure is a reference cycle that would keep the
    decoded columns alive until the cyclic garbage collector runs.
    """
    if not node.cantools_ok:
        st.undecodable |= st.everywhere if reach is None else reach
    for i in node.signals:
        r = _and(reach, st.avail[i])
        if r is None:
            st.full[i] = True
        elif not st.full[i]:
            st.present[i] = r.copy() if st.present[i] is None else (st.present[i] | r)
    for mux in node.muxes:
        mreach = _and(reach, st.avail[mux.signal])
        keys, ok = _mux_numbers(st.values[mux.signal])
        valid = _isin(keys, mux.valid_ids)
        if ok is not None:
            valid &= ok
        st.unknown |= ~valid if mreach is None else (mreach & ~valid)
        for ids, child in mux.branches:
            sel = _isin(keys, ids)
            if ok is not None:
                sel &= ok
            _walk(child, sel if mreach is None else (mreach & sel), st)


def decode_matrix(plan: MessagePlan, mat: np.ndarray,
                  nbytes: np.ndarray) -> tuple[dict[str, Any], dict[str, int]]:
    """Decode all rows of a payload matrix [n, plan.width]: column -> values (numpy/arrow, null where absent).

    `nbytes` holds each frame's real payload length; signals whose bits lie past it are null.
    Also returns per-frame counts: 'mux_unknown' and 'cantools_undecodable'.
    """
    n = mat.shape[0]
    win = _Windows(mat)
    values: list[np.ndarray] = []
    avail: list[np.ndarray | None] = []
    min_bits = int(nbytes.min()) * 8 if n else 0
    for s in plan.signals:
        values.append(scale_values(s, raw_values(s, extract_raw(s, win))))
        avail.append(None if s.need_bits <= min_bits else (nbytes.astype(np.int64) * 8 >= s.need_bits))

    state = _Presence(n, len(plan.signals), values, avail)
    _walk(plan.root, None, state)
    everywhere, present, full = state.everywhere, state.present, state.full
    unknown, undecodable = state.unknown, state.undecodable

    out: dict[str, Any] = {}
    for i, s in enumerate(plan.signals):
        mask = None if full[i] else (everywhere if present[i] is None else ~present[i])
        out[s.column] = _to_arrow(s, values[i], mask)
    return out, {"mux_unknown": int(unknown.sum()), "cantools_undecodable": int(undecodable.sum())}


_NUMPY_DTYPES = {"Int64": np.int64, "UInt64": np.uint64, "Float64": np.float64}


def _to_arrow(s: SignalPlan, v: np.ndarray, null_mask: np.ndarray | None) -> pa.Array:
    """One decoded signal column: the plan's dtype, null where `null_mask` (zero-copy from numpy)."""
    if s.dtype == "Decimal":  # rare: values beyond 64 bits, built from Python ints
        return pa.array(v.tolist(), type=pa.decimal128(DECIMAL_DIGITS, 0), mask=null_mask)
    if v.dtype == object:
        v = np.array(v.tolist(), dtype=np.float64)
    v = v.astype(_NUMPY_DTYPES[s.dtype], copy=False)
    return arrow_from_numpy(v, valid=None if null_mask is None else ~null_mask)


# --------------------------------------------------------------------------------------------- payload matrix


def payload_buffers(data: pl.Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(starts, ends, values) of a binary column: byte offsets into one uint8 buffer; nulls are empty."""
    arr = data.rechunk().to_arrow(compat_level=pl.CompatLevel.oldest())  # large_binary, converted by polars
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.chunk(0) if arr.num_chunks == 1 else pa.concat_arrays(arr.chunks)
    bufs = arr.buffers()
    n = len(arr)
    offs = np.frombuffer(bufs[1], dtype=np.int64, count=n + 1, offset=arr.offset * 8)
    vals = np.frombuffer(bufs[2], dtype=np.uint8) if bufs[2] is not None else np.zeros(0, np.uint8)
    starts, ends = offs[:-1], offs[1:]
    if arr.null_count:
        bits = np.unpackbits(np.frombuffer(bufs[0], np.uint8), bitorder="little")[arr.offset : arr.offset + n]
        ends = np.where(bits == 0, starts, ends)
    return starts, ends, vals


def payload_matrix(starts: np.ndarray, lens: np.ndarray, vals: np.ndarray, width: int) -> np.ndarray:
    """A zero-padded uint8 matrix [n, width] holding each payload's first `width` bytes (gathers, no loop)."""
    n = len(starts)
    mat = np.zeros((n, width), dtype=np.uint8)
    if n == 0 or len(vals) == 0:
        return mat
    take = np.minimum(lens, width)
    full = take == width
    if len(vals) >= width:
        # Rows holding `width` bytes: one strided row gather (each row a contiguous copy).
        windows = sliding_window_view(vals, width)
        if bool(full.all()):
            return windows[starts]
        mat[full] = windows[starts[full]]
    part = np.flatnonzero(~full)
    if len(part):
        cols = np.arange(width, dtype=np.int64)
        ok = cols[None, :] < take[part, None]
        idx = np.where(ok, starts[part, None] + cols, 0)
        mat[part] = np.where(ok, vals[idx], np.uint8(0))
    return mat


_INLINE = 12  # Arrow binary views hold payloads of up to 12 bytes inline


# ---------------------------------------------------------------------------------------------- lookup



@dataclass
class _Target:
    key: str
    plan: MessagePlan
    dbc: LoadedDbc


class _Resolver:
    """Maps (bus, id, extended) to a compiled message: exact id first, then (J1939) the PGN."""

    def __init__(self, bus_dbcs: BusDbcs, j1939: bool) -> None:
        self.bus_dbcs = bus_dbcs
        self.j1939 = j1939
        self.warnings: list[str] = []
        self._plans: dict[tuple[int, int], MessagePlan | None] = {}
        self._names: dict[str, tuple[str, int]] = {}  # table key -> (dbc sha, frame id | ext flag)
        self._tables: dict[tuple[str, str, int], str] = {}
        self._per_bus: dict[str, MessageLookup] = {}

    def resolve(self, bus: str, frame_id: int, extended: bool) -> _Target | None:
        if bus not in self._per_bus:
            self._per_bus[bus] = MessageLookup(self.bus_dbcs.for_bus(bus), j1939=self.j1939, bus=bus)
            self.warnings.extend(self._per_bus[bus].warnings)
        hit = self._per_bus[bus].find(frame_id, extended)
        return None if hit is None else self._target(*hit)

    def _target(self, dbc: LoadedDbc, msg: DbcMessage) -> _Target | None:
        fid = int(msg.frame_id) | (EXT_FLAG if msg.is_extended_frame else 0)
        ck = (dbc.sha256, msg.name, fid)
        if ck not in self._tables:
            key = msg.name
            if key in self._names and self._names[key] != (dbc.sha256, fid):
                key = f"{msg.name}__{dbc.name}"
                k = 2
                while key in self._names and self._names[key] != (dbc.sha256, fid):
                    key = f"{msg.name}__{dbc.name}_{k}"
                    k += 1
                self.warnings.append(
                    f"message name {msg.name} is defined differently by several DBCs; "
                    f"{dbc.path}'s (0x{msg.frame_id:X}) is written as {key!r}"
                )
            self._names[key] = (dbc.sha256, fid)
            self._tables[ck] = key
        pk = (id(dbc), id(msg))
        if pk not in self._plans:
            try:
                self._plans[pk] = msg.plan()
                self.warnings.extend(f"{dbc.path}: {w}" for w in self._plans[pk].warnings)
            except ValueError as e:
                self._plans[pk] = None
                self.warnings.append(f"{dbc.path}: {e}; its frames are counted as unknown")
        plan = self._plans[pk]
        return None if plan is None else _Target(self._tables[ck], plan, dbc)


# ---------------------------------------------------------------------------------------------- decode


_REQUIRED = (("t_ns", "Int64"), ("bus", "String"), ("id", "UInt32"), ("extended", "Boolean"),
             ("data", "Binary"))


def _prepare(frames: pl.DataFrame) -> pl.DataFrame:
    missing = [c for c, _ in _REQUIRED if c not in frames.columns]
    if missing:
        raise ValueError(f"frames table lacks columns {missing} (see pipeline.frames.schema)")
    f = (frames.select([pl.col(c).cast(getattr(pl, t)) for c, t in _REQUIRED])
         .with_columns(pl.col("bus").fill_null("")))
    nulls = {c: f[c].null_count() for c in ("t_ns", "id", "extended")}
    if any(nulls.values()):
        raise ValueError(f"frames table has null values in {nulls} (the frames contract forbids them)")
    return f


class _TablePayloads:
    """The `data` column of a frames table, gathered into per-group payloads.

    polars stores binary data as Arrow binary views: 16 bytes per frame, the length and then up to 12
    payload bytes inline. Classic CAN payloads are all inline, so one gather of the 16-byte views of a
    group's frames yields both the lengths and the payload bytes. Longer payloads (CAN FD) and nulls use
    the offsets of a large-binary copy of the column, made once on demand.
    """

    def __init__(self, data: pl.Series) -> None:
        self._data = data
        self._generic: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.views: np.ndarray | None = None
        arr = data.rechunk().to_arrow(compat_level=pl.CompatLevel.newest())  # zero-copy views
        if isinstance(arr, pa.ChunkedArray):
            arr = arr.chunk(0) if arr.num_chunks == 1 else None
        if arr is not None and arr.type == pa.binary_view() and arr.null_count == 0 and len(arr):
            self._arr = arr  # keeps the buffer alive
            n = len(arr)
            self.views = np.frombuffer(arr.buffers()[1], np.uint64, count=2 * n,
                                       offset=16 * arr.offset).reshape(n, 2)

    def take(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """(lengths, inline views or None, zero-padded byte matrix or None) of the frames at `rows`."""
        if self.views is not None:
            v = np.take(self.views, rows, axis=0)  # ~7x faster than views[rows] for 2-d rows
            lens = (v[:, 0] & _U64(0xFFFFFFFF)).astype(np.int64)
            if not len(rows) or int(lens.max()) <= _INLINE:
                return lens, v, None
        if self._generic is None:
            self._generic = payload_buffers(self._data)
        starts, ends, vals = self._generic
        lens = ends[rows] - starts[rows]
        return lens, None, payload_matrix(starts[rows], lens, vals, max(1, int(lens.max(initial=0))))


@dataclass
class _Group:
    """The frames of one (bus, id, extended) key in file order; arrays are gathered on first use."""

    bus: str
    frame_id: int
    extended: bool
    first: int  # file position of the first frame: groups resolve in order of first appearance
    count: int
    load: Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]]
    # load() -> (ordinal, t_ns, lens, views, mat); ordinal: file position of each frame


def _table_groups(frames: pl.DataFrame) -> list[_Group]:
    """The groups of a frames table (ordinal = row number)."""
    f = _prepare(frames)
    if f.height == 0:
        return []
    g = (
        f.select("bus", "id", "extended")
        .with_row_index("row")
        .group_by(["bus", "id", "extended"], maintain_order=True)
        .agg(pl.col("row"), pl.len().alias("n"))
    )
    flat = g["row"].explode().to_numpy().astype(np.intp)  # numpy gathers twice as fast with intp
    counts = g["n"].to_numpy()
    bounds = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=bounds[1:])
    t_all = f["t_ns"].to_numpy()
    payloads = _TablePayloads(f["data"])

    def loader(rows: np.ndarray):  # noqa: ANN202
        def load():  # noqa: ANN202
            lens, views, mat = payloads.take(rows)
            return rows.astype(np.int64), t_all[rows], lens, views, mat
        return load

    return [_Group(b, int(i), bool(e), int(flat[bounds[k]]), int(m), loader(flat[bounds[k] : bounds[k + 1]]))
            for k, (b, i, e, m) in enumerate(g.select("bus", "id", "extended", "n").iter_rows())]


def _grouped_groups(parts: Iterable[Any]) -> tuple[list[_Group], int]:
    """The groups of pre-grouped frames (pipeline.frames.candump.GroupedFrames), and their frame count."""
    out: list[_Group] = []
    n = 0
    for p in parts:
        n += int(p.bounds[-1])

        def loader(p: Any, a: int, b: int):  # noqa: ANN202
            def load():  # noqa: ANN202
                return (p.line[a:b], p.t_ns[a:b], p.lens[a:b], None if p.views is None else p.views[a:b],
                        None if p.mat is None else p.mat[a:b])
            return load

        for k, (bus, fid, ext) in enumerate(p.keys):
            a, b = int(p.bounds[k]), int(p.bounds[k + 1])
            out.append(_Group(bus, int(fid), bool(ext), int(p.first[k]), b - a, loader(p, a, b)))
    return out, n


def _as_matrix(views: np.ndarray | None, mat: np.ndarray | None, width: int) -> np.ndarray:
    """Payload bytes [n, >= width] from inline views ([n, 2] uint64), 8-byte payload words ([n] uint64)
    or a zero-padded matrix; the result may be a strided view (rows apart, bytes of a row contiguous)."""
    if views is not None:
        inline = (views.view(np.uint8).reshape(-1, 8) if views.ndim == 1
                  else views.view(np.uint8).reshape(-1, 16)[:, 4:16])
        if width <= inline.shape[1]:
            return inline
        mat = inline
    assert mat is not None
    if mat.shape[1] >= width:
        return mat
    out = np.zeros((mat.shape[0], width), np.uint8)
    out[:, : mat.shape[1]] = mat
    return out


def _message_arrays(groups: list[_Group], width: int):  # noqa: ANN202
    """One message's frames from its groups, merged into file order: (t_ns, lens, views, mat, group index)."""
    loaded = [g.load() for g in groups]
    if len(loaded) == 1:
        _, t, lens, views, mat = loaded[0]
        return t, lens, views, mat, None
    # Groups come in order of their first frame; they interleave only when one message has several keys
    # (buses, or J1939 source addresses) within one stretch: only then is a merge sort needed.
    ordered = all(int(a[0][-1]) < int(b[0][0])  # groups are never empty
                  for a, b in itertools.pairwise(loaded))
    order = None if ordered else np.argsort(np.concatenate([x[0] for x in loaded]), kind="stable")

    def cat(parts: list[np.ndarray]) -> np.ndarray:
        out = np.concatenate(parts)
        return out if order is None else np.take(out, order, axis=0)

    t = cat([x[1] for x in loaded])
    lens = cat([x[2] for x in loaded])
    keys = {(g.bus, g.frame_id & 0xFF) for g in groups}
    which = cat([np.full(g.count, i, np.int64) for i, g in enumerate(groups)]) if len(keys) > 1 else None
    if all(x[3] is not None and x[3].ndim == loaded[0][3].ndim for x in loaded):
        return t, lens, cat([x[3] for x in loaded]), None, which
    w = max(width, *(x[4].shape[1] for x in loaded if x[4] is not None))
    return t, lens, None, cat([_as_matrix(x[3], x[4], w)[:, :w] for x in loaded]), which


@dataclass
class MessageTotal:
    """Running totals of one message over every table a FrameDecoder has decoded."""

    name: str
    plan: MessagePlan
    dbc: LoadedDbc
    counts: MessageCounts = field(default_factory=MessageCounts)
    buses: tuple[str, ...] = ()
    last_t: int | None = None
    resort: bool = False  # a later table started before an earlier one ended: rows need a global sort

    def add(self, table: MessageTable) -> None:
        c = self.counts
        for k, v in table.counts.to_dict().items():
            setattr(c, k, getattr(c, k) + v)
        self.buses = tuple(sorted(set(self.buses) | set(table.buses)))
        if table.arrow.num_rows:
            t = table.arrow.column("t_ns")
            first, last = int(t[0].as_py()), int(t[-1].as_py())
            if self.last_t is not None and first < self.last_t:
                self.resort = True
            self.last_t = max(last, self.last_t if self.last_t is not None else last)


@dataclass
class DecodeTotals:
    """What a FrameDecoder decoded so far: the same fields summary_dict reads from a DecodeResult."""

    messages: dict[str, MessageTotal] = field(default_factory=dict)
    frames: int = 0
    j1939: bool = False
    allow_truncated: bool = False
    warnings: list[str] = field(default_factory=list)
    _unknown: dict[tuple[str, int, bool], int] = field(default_factory=dict)

    @property
    def unknown_rows(self) -> list[tuple[str, int, bool, int]]:
        return _sorted_unknown((b, i, e, c) for (b, i, e), c in self._unknown.items())

    @property
    def unknown(self) -> pl.DataFrame:
        return _unknown_table(self.unknown_rows)

    @property
    def unknown_frames(self) -> int:
        return sum(self._unknown.values())

    @property
    def decoded_frames(self) -> int:
        return sum(m.counts.decoded for m in self.messages.values())


class FrameDecoder:
    """Decodes frames tables, one after the other (a recording, or the chunks of a long one), with one set
    of DBCs: message table names, warnings and per-message totals are shared by all the tables.

    `decode` takes a frames table; `decode_grouped` takes frames the reader already grouped by key
    (pipeline.frames.candump.GroupedFrames: the candump fast path, no frames table in between). Both give
    the same result for the same frames. `workers` threads decode messages in parallel (numpy releases the
    GIL in its array operations); by default one more than there are cores.
    """

    def __init__(self, dbcs: BusDbcs | LoadedDbc | Database | Mapping[str, Any], *, j1939: bool = False,
                 allow_truncated: bool = False, workers: int | None = None) -> None:
        self.bus_dbcs = as_bus_dbcs(dbcs)
        self.j1939 = j1939
        self.allow_truncated = allow_truncated
        # one thread more than cores: while one writes (pyarrow, no GIL) the others keep numpy busy
        self.workers = workers if workers is not None else min(4, (os.cpu_count() or 1) + 1)
        self._resolver = _Resolver(self.bus_dbcs, j1939)
        self._seen_warnings = 0
        self.totals = DecodeTotals(j1939=j1939, allow_truncated=allow_truncated,
                                   warnings=list(self.bus_dbcs.warnings))

    def decode(self, frames: pl.DataFrame, *,
               sink: Callable[[MessageTable], None] | None = None) -> DecodeResult:
        """Decode one frames table; `sink(table)` is called (from a worker thread) as each message is done."""
        return self._decode(_table_groups(frames), frames.height, sink)

    def decode_grouped(self, parts: Iterable[Any], *, sink: Callable[[MessageTable], None] | None = None
                       ) -> DecodeResult:
        """Decode frames grouped by key (GroupedFrames parts of one stretch of a log, in file order)."""
        return self._decode(*_grouped_groups(parts), sink)

    def _decode(self, groups: list[_Group], n: int,
                sink: Callable[[MessageTable], None] | None) -> DecodeResult:
        per_message: dict[str, list[_Group]] = {}
        targets: dict[str, _Target] = {}
        unknown: dict[tuple[str, int, bool], int] = {}
        for g in sorted(groups, key=lambda g: g.first):  # resolve in order of first appearance
            t = self._resolver.resolve(g.bus, g.frame_id, g.extended or g.frame_id > 0x7FF)
            if t is None:
                k = (g.bus, g.frame_id, g.extended)
                unknown[k] = unknown.get(k, 0) + g.count
                continue
            per_message.setdefault(t.key, []).append(g)
            targets[t.key] = t

        def one(key: str) -> MessageTable:
            table = _decode_message(targets[key], per_message[key], self.allow_truncated, self.j1939)
            if sink is not None:
                sink(table)
            return table

        names = sorted(per_message)
        workers = min(self.workers, len(names))
        if workers > 1 and n >= 50_000:
            # biggest messages first, so no thread is left with a big one at the end
            cost = {k: sum(g.count for g in per_message[k]) * (len(targets[k].plan.signals) + 2)
                    for k in names}
            with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="n2c-decode") as pool:
                done = dict(zip(sorted(names, key=lambda k: -cost[k]),
                                pool.map(one, sorted(names, key=lambda k: -cost[k])), strict=True))
            messages = {k: done[k] for k in names}
        else:
            messages = {k: one(k) for k in names}

        unknown_rows = _sorted_unknown((b, i, e, c) for (b, i, e), c in unknown.items())
        new_warnings = self._resolver.warnings[self._seen_warnings :]
        self._seen_warnings = len(self._resolver.warnings)
        self._add_totals(messages, unknown_rows, n, new_warnings)
        warnings = list(self.bus_dbcs.warnings) + self._resolver.warnings
        return DecodeResult(messages, unknown_rows, n, j1939=self.j1939, allow_truncated=self.allow_truncated,
                            warnings=warnings)

    def _add_totals(self, messages: dict[str, MessageTable], unknown_rows: list, n: int, warnings: list[str]
                    ) -> None:
        tot = self.totals
        tot.frames += n
        tot.warnings.extend(warnings)
        for bus, fid, ext, count in unknown_rows:
            tot._unknown[(bus, fid, ext)] = tot._unknown.get((bus, fid, ext), 0) + count
        for key, table in messages.items():
            if key not in tot.messages:
                tot.messages[key] = MessageTotal(key, table.plan, table.dbc)
            tot.messages[key].add(table)
        tot.messages = dict(sorted(tot.messages.items()))


def decode_frames(
    frames: pl.DataFrame,
    dbcs: BusDbcs | LoadedDbc | Database | Mapping[str, Any],
    *,
    j1939: bool = False,
    allow_truncated: bool = False,
) -> DecodeResult:
    """Decode a frames table with the DBCs of each bus into per-message tables with cantools' exact values.

    `dbcs`: a BusDbcs (from load_dbcs), one DBC for every bus, or a mapping bus -> DBC ('*' = every bus).
    `j1939`: extended frames with no exact id match are matched by PGN (priority and source address ignored);
    tables of extended messages then carry a `j1939_sa` column. `allow_truncated`: decode short frames
    partially, like cantools' `allow_truncated=True`, instead of dropping them.
    """
    return FrameDecoder(dbcs, j1939=j1939, allow_truncated=allow_truncated).decode(frames)


def _decode_message(t: _Target, groups: list[_Group], allow_truncated: bool, j1939: bool) -> MessageTable:
    plan = t.plan
    ts, lens, views, mat, which = _message_arrays(groups, plan.width)
    counts = MessageCounts(frames=len(ts))
    short = lens < plan.length
    counts.short = int(short.sum())
    counts.long = int((lens > plan.length).sum())
    keep: np.ndarray | None = None
    if counts.short and not allow_truncated:
        keep = np.flatnonzero(~short)
    if len(ts) > 1:
        tk = ts if keep is None else ts[keep]
        if bool(np.any(tk[1:] < tk[:-1])):
            order = np.argsort(tk, kind="stable")
            keep = order if keep is None else keep[order]
    if keep is not None:
        ts, lens = ts[keep], lens[keep]
        views = None if views is None else np.take(views, keep, axis=0)
        mat = None if mat is None else np.take(mat, keep, axis=0)
        which = None if which is None else which[keep]

    payload = _as_matrix(views, mat, plan.width)[:, : plan.width]
    columns, stats = decode_matrix(plan, payload, lens)
    counts.mux_unknown = stats["mux_unknown"]
    counts.cantools_undecodable = stats["cantools_undecodable"]
    counts.decoded = len(ts)

    buses = tuple(sorted({g.bus for g in groups}))
    n = len(ts)
    if which is None or len(buses) == 1:
        bus = repeated_strings(list(buses[:1]), None, n)
    else:
        bus = repeated_strings([g.bus for g in groups], which, n)
    head: dict[str, pa.Array] = {"t_ns": arrow_from_numpy(np.ascontiguousarray(ts, np.int64)), "bus": bus}
    if j1939 and plan.extended:
        sa = np.array([g.frame_id & 0xFF for g in groups], np.uint8)
        head["j1939_sa"] = arrow_from_numpy(np.full(n, sa[0], np.uint8) if which is None else sa[which])
    cols = {**head, **columns}
    always = set(head) | never_null_columns(plan, allow_truncated)
    schema = pa.schema([pa.field(k, v.type, nullable=k not in always) for k, v in cols.items()])
    table = pa.Table.from_arrays(list(cols.values()), schema=schema)
    return MessageTable(name=t.key, plan=plan, dbc=t.dbc, arrow=table, counts=counts, buses=buses)


def never_null_columns(plan: MessagePlan, allow_truncated: bool) -> set[str]:
    """Signal columns that hold a value in every row whatever the frames: outside any multiplexer and inside
    the message's length (frames shorter than it are dropped unless `allow_truncated`). The Parquet files
    declare them required (not nullable), which also spares the writer their definition levels."""
    if allow_truncated:
        return set()
    return {plan.signals[i].column for i in plan.root.signals if plan.signals[i].need_bits <= 8 * plan.length}


def repeated_strings(names: list[str], codes: np.ndarray | None, n: int) -> pa.Array:
    """A large_string column of `n` rows: names[codes[i]] (codes None: all names[0]), built from numpy."""
    if n == 0 or not names:
        return pa.array([], pa.large_string()) if n == 0 else pa.nulls(n, pa.large_string())
    enc = [b.encode() for b in names]
    if codes is None or len(set(enc)) == 1:
        k = len(enc[0])
        offsets = np.arange(n + 1, dtype=np.int64) * k
        data = np.frombuffer(enc[0] * n, np.uint8) if k else np.zeros(0, np.uint8)
    else:
        codes = np.asarray(codes, np.intp)
        lens = np.array([len(e) for e in enc], np.int64)
        name_start = np.zeros(len(enc), np.int64)
        np.cumsum(lens[:-1], out=name_start[1:])
        row_len = lens[codes]
        offsets = np.zeros(n + 1, np.int64)
        np.cumsum(row_len, out=offsets[1:])
        pos = (np.repeat(name_start[codes] - offsets[:-1], row_len)
               + np.arange(int(offsets[-1]), dtype=np.int64))
        data = np.frombuffer(b"".join(enc), np.uint8)[pos]
    return pa.Array.from_buffers(pa.large_string(), n, [None, pa.py_buffer(offsets), pa.py_buffer(data)])


def summary_dict(result: DecodeResult | DecodeTotals, *, max_unknown: int = 50) -> dict[str, Any]:
    """A JSON-ready decode summary for the CLI: totals, per-message counters, top unknown ids, warnings."""
    counts = [m.counts for m in result.messages.values()]
    return {
        "frames": result.frames,
        "decoded": result.decoded_frames,
        "messages": len(result.messages),
        "unknown_ids": len(result.unknown_rows),
        "unknown_frames": result.unknown_frames,
        "short_frames": sum(c.short for c in counts),
        "dlc_mismatch_frames": sum(c.long for c in counts),
        "mux_unknown_frames": sum(c.mux_unknown for c in counts),
        "cantools_undecodable_frames": sum(c.cantools_undecodable for c in counts),
        "j1939": result.j1939,
        "allow_truncated": result.allow_truncated,
        "by_message": {
            k: {
                "frame_id": f"0x{m.plan.frame_id:X}",
                "extended": m.plan.extended,
                "dbc": m.dbc.path,
                "dbc_sha256": m.dbc.sha256,
                "buses": list(m.buses),
                "signals": len(m.plan.signals),
                **m.counts.to_dict(),
            }
            for k, m in result.messages.items()
        },
        "unknown": [
            {"bus": b, "id": f"0x{i:X}", "extended": e, "frames": int(c)}
            for b, i, e, c in result.unknown_rows[:max_unknown]
        ],
        "unknown_truncated": len(result.unknown_rows) > max_unknown,
        "warnings": list(result.warnings),
    }
