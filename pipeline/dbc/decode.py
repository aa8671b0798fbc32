"""Decode a frames table into one polars table per DBC message, vectorised, with cantools' exact values.

Frames are grouped by (bus, id, extended); each message's payloads become a uint8 matrix [n, width] and
every signal is pulled out with uint64 bit arithmetic over whole columns (a Python loop runs per message
and per signal, never per frame). Values equal ``db.decode_message(id, data, decode_choices=False)``
for every frame cantools decodes. Frames cantools refuses are handled like this, and always counted:

* payload shorter than the DBC length: dropped (cantools raises), or with ``allow_truncated=True`` decoded
  like ``decode_message(..., allow_truncated=True)``: signals not fully inside the payload are null;
* payload longer than the DBC length (DLC mismatch): decoded from the first ``length`` bytes, as cantools does;
* multiplexer value that selects no branch (cantools raises): the row is kept, the branch's signals are null;
* message cantools cannot unpack (DBC loaded with strict=False, overlapping or oversize signals): each signal
  is read at its declared bit position (bytes past the payload give null).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
from cantools.database.can import Database, Message
from numpy.lib.stride_tricks import sliding_window_view

from pipeline.dbc.load import EXT_FLAG, BusDbcs, LoadedDbc, MessageLookup, as_bus_dbcs
from pipeline.dbc.plan import (
    DECIMAL_DIGITS,
    CodecPlan,
    MessagePlan,
    SignalPlan,
    compile_message,
)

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
    """One decoded message: its table (t_ns, bus, one column per signal), plan, DBC and counters."""

    name: str
    plan: MessagePlan
    dbc: LoadedDbc
    df: pl.DataFrame
    counts: MessageCounts
    buses: tuple[str, ...] = ()


@dataclass
class DecodeResult:
    """Decoded tables per message name, per-message counters, and frames no DBC message matched."""

    messages: dict[str, MessageTable]
    unknown: pl.DataFrame
    frames: int
    j1939: bool = False
    allow_truncated: bool = False
    warnings: list[str] = field(default_factory=list)

    @property
    def tables(self) -> dict[str, pl.DataFrame]:
        return {k: m.df for k, m in self.messages.items()}

    @property
    def counts(self) -> dict[str, MessageCounts]:
        return {k: m.counts for k, m in self.messages.items()}

    @property
    def unknown_frames(self) -> int:
        return int(self.unknown["frames"].sum()) if self.unknown.height else 0

    @property
    def decoded_frames(self) -> int:
        return sum(m.counts.decoded for m in self.messages.values())


UNKNOWN_SCHEMA = {"bus": pl.String, "id": pl.UInt32, "extended": pl.Boolean, "frames": pl.UInt64}


# ---------------------------------------------------------------------------------------------- bit extraction


class _Windows:
    """64-bit windows of a payload matrix, read once per (first byte, byte order) and shared by signals."""

    def __init__(self, mat: np.ndarray) -> None:
        self.mat = np.ascontiguousarray(mat)
        self._cache: dict[tuple[int, bool], np.ndarray] = {}

    def get(self, b0: int, big: bool) -> np.ndarray:
        key = (b0, big)
        w = self._cache.get(key)
        if w is None:
            mat = self.mat
            # A strided (possibly unaligned) view of 8 bytes per row, copied once into native uint64.
            view = np.ndarray((mat.shape[0],), dtype=">u8" if big else "<u8", buffer=mat, offset=b0,
                              strides=(mat.shape[1],))
            w = view.astype(_U64)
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
    """Apply cantools' conversion exactly: same operation order and operand types as Python's `raw*scale+offset`.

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


def decode_matrix(plan: MessagePlan, mat: np.ndarray, nbytes: np.ndarray) -> tuple[dict[str, Any], dict[str, int]]:
    """Decode all rows of a payload matrix [n, plan.width]: column -> values (numpy/arrow, nulls where absent).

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

    everywhere = np.ones(n, dtype=bool)
    present: list[np.ndarray | None] = [None] * len(plan.signals)  # rows where the signal is decoded
    full: list[bool] = [False] * len(plan.signals)  # decoded in every row
    unknown = np.zeros(n, dtype=bool)
    undecodable = np.zeros(n, dtype=bool)

    def walk(node: CodecPlan, reach: np.ndarray | None) -> None:
        if not node.cantools_ok:
            undecodable[...] |= everywhere if reach is None else reach
        for i in node.signals:
            r = _and(reach, avail[i])
            if r is None:
                full[i] = True
            elif not full[i]:
                present[i] = r.copy() if present[i] is None else (present[i] | r)
        for mux in node.muxes:
            mreach = _and(reach, avail[mux.signal])
            keys, ok = _mux_numbers(values[mux.signal])
            valid = _isin(keys, mux.valid_ids)
            if ok is not None:
                valid &= ok
            bad = ~valid if mreach is None else (mreach & ~valid)
            unknown[...] |= bad
            for ids, child in mux.branches:
                sel = _isin(keys, ids)
                if ok is not None:
                    sel &= ok
                walk(child, sel if mreach is None else (mreach & sel))

    walk(plan.root, None)

    out: dict[str, Any] = {}
    for i, s in enumerate(plan.signals):
        mask = None if full[i] else (everywhere if present[i] is None else ~present[i])
        out[s.column] = _to_arrow(s, values[i], mask)
    return out, {"mux_unknown": int(unknown.sum()), "cantools_undecodable": int(undecodable.sum())}


def _to_arrow(s: SignalPlan, v: np.ndarray, null_mask: np.ndarray | None) -> pa.Array:
    if s.dtype == "Decimal":
        return pa.array(v.tolist(), type=pa.decimal128(DECIMAL_DIGITS, 0), mask=null_mask)
    if v.dtype == object:
        v = np.array(v.tolist(), dtype=np.float64)
    arrow_type = {"Int64": pa.int64(), "UInt64": pa.uint64(), "Float64": pa.float64()}[s.dtype]
    return pa.array(np.ascontiguousarray(v), type=arrow_type, mask=null_mask)


# ---------------------------------------------------------------------------------------------- payload matrix


def payload_buffers(data: pl.Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(starts, ends, values) of a binary column: byte offsets into one uint8 buffer; a null payload is empty."""
    arr = data.to_arrow()
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    if arr.type != pa.large_binary():
        arr = arr.cast(pa.large_binary())
    bufs = arr.buffers()
    offs = np.frombuffer(bufs[1], dtype=np.int64, count=len(arr) + 1, offset=arr.offset * 8)
    vals = np.frombuffer(bufs[2], dtype=np.uint8) if bufs[2] is not None else np.zeros(0, np.uint8)
    starts, ends = offs[:-1], offs[1:]
    if arr.null_count:
        ends = np.where(np.asarray(arr.is_null()), starts, ends)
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

    def _target(self, dbc: LoadedDbc, msg: Message) -> _Target | None:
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
                self._plans[pk] = compile_message(msg)
                self.warnings.extend(f"{dbc.path}: {w}" for w in self._plans[pk].warnings)
            except ValueError as e:
                self._plans[pk] = None
                self.warnings.append(f"{dbc.path}: {e}; its frames are counted as unknown")
        plan = self._plans[pk]
        return None if plan is None else _Target(self._tables[ck], plan, dbc)


# ---------------------------------------------------------------------------------------------- decode


REQUIRED = {"t_ns": pl.Int64, "bus": pl.String, "id": pl.UInt32, "extended": pl.Boolean, "data": pl.Binary}


def _prepare(frames: pl.DataFrame) -> pl.DataFrame:
    missing = [c for c in REQUIRED if c not in frames.columns]
    if missing:
        raise ValueError(f"frames table lacks columns {missing} (see pipeline.frames.schema)")
    f = frames.select([pl.col(c).cast(t) for c, t in REQUIRED.items()]).with_columns(pl.col("bus").fill_null(""))
    nulls = {c: f[c].null_count() for c in ("t_ns", "id", "extended")}
    if any(nulls.values()):
        raise ValueError(f"frames table has null values in {nulls} (the frames contract forbids them)")
    return f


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
    bus_dbcs = as_bus_dbcs(dbcs)
    f = _prepare(frames)
    n = f.height
    resolver = _Resolver(bus_dbcs, j1939)
    groups = (
        f.select("bus", "id", "extended")
        .with_row_index("row")
        .group_by(["bus", "id", "extended"], maintain_order=True)
        .agg(pl.col("row"), pl.len().alias("n"))
    )
    flat = groups["row"].explode().to_numpy() if n else np.zeros(0, np.int64)
    bounds = np.concatenate([[0], np.cumsum(groups["n"].to_numpy())]).astype(np.int64)
    per_message: dict[str, list[np.ndarray]] = {}
    targets: dict[str, _Target] = {}
    buses: dict[str, set[str]] = {}
    unknown_rows: list[tuple[str, int, bool, int]] = []
    for g, (bus, fid, ext, count) in enumerate(groups.select("bus", "id", "extended", "n").iter_rows()):
        t = resolver.resolve(bus, int(fid), bool(ext) or fid > 0x7FF)
        if t is None:
            unknown_rows.append((bus, int(fid), bool(ext), int(count)))
            continue
        per_message.setdefault(t.key, []).append(flat[bounds[g] : bounds[g + 1]])
        targets[t.key] = t
        buses.setdefault(t.key, set()).add(bus)

    starts_all, ends_all, vals = payload_buffers(f["data"])
    t_all = f["t_ns"].to_numpy()
    bus_col = f["bus"]
    id_all = f["id"].to_numpy() if j1939 else None

    messages: dict[str, MessageTable] = {}
    for key in sorted(per_message):
        t = targets[key]
        parts = per_message[key]
        rows = parts[0] if len(parts) == 1 else np.sort(np.concatenate(parts))
        messages[key] = _decode_message(
            t, rows, starts_all, ends_all, vals, t_all, bus_col, id_all, allow_truncated, tuple(sorted(buses[key]))
        )

    unknown = pl.DataFrame(unknown_rows, schema=UNKNOWN_SCHEMA, orient="row").sort(
        ["frames", "bus", "id"], descending=[True, False, False]
    )
    warnings = list(bus_dbcs.warnings) + resolver.warnings
    return DecodeResult(messages, unknown, n, j1939=j1939, allow_truncated=allow_truncated, warnings=warnings)


def _decode_message(
    t: _Target,
    rows: np.ndarray,
    starts_all: np.ndarray,
    ends_all: np.ndarray,
    vals: np.ndarray,
    t_all: np.ndarray,
    bus_col: pl.Series,
    id_all: np.ndarray | None,
    allow_truncated: bool,
    buses: tuple[str, ...],
) -> MessageTable:
    plan = t.plan
    starts = starts_all[rows]
    lens = ends_all[rows] - starts
    counts = MessageCounts(frames=len(rows))
    short = lens < plan.length
    counts.short = int(short.sum())
    counts.long = int((lens > plan.length).sum())
    if counts.short and not allow_truncated:
        keep = ~short
        rows, starts, lens = rows[keep], starts[keep], lens[keep]
    ts = t_all[rows]
    if len(ts) > 1 and bool(np.any(ts[1:] < ts[:-1])):
        order = np.argsort(ts, kind="stable")
        rows, starts, lens, ts = rows[order], starts[order], lens[order], ts[order]

    mat = payload_matrix(starts, lens, vals, plan.width)
    columns, stats = decode_matrix(plan, mat, lens)
    counts.mux_unknown = stats["mux_unknown"]
    counts.cantools_undecodable = stats["cantools_undecodable"]
    counts.decoded = len(rows)

    bus = pl.repeat(buses[0], len(rows), dtype=pl.String, eager=True) if len(buses) == 1 else bus_col.gather(rows)
    head: dict[str, Any] = {"t_ns": pl.Series("t_ns", ts, dtype=pl.Int64), "bus": bus}
    if id_all is not None and plan.extended:
        head["j1939_sa"] = pl.Series("j1939_sa", (id_all[rows] & 0xFF).astype(np.uint8), dtype=pl.UInt8)
    df = pl.DataFrame([*(s.alias(k) for k, s in head.items()),
                       *(pl.Series(k, v) for k, v in columns.items())])
    return MessageTable(name=t.key, plan=plan, dbc=t.dbc, df=df, counts=counts, buses=buses)


def summary_dict(result: DecodeResult, *, max_unknown: int = 50) -> dict[str, Any]:
    """A JSON-ready summary of a decode for the CLI: totals, per-message counters, top unknown ids, warnings."""
    counts = [m.counts for m in result.messages.values()]
    return {
        "frames": result.frames,
        "decoded": result.decoded_frames,
        "messages": len(result.messages),
        "unknown_ids": result.unknown.height,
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
            for b, i, e, c in result.unknown.head(max_unknown).iter_rows()
        ],
        "unknown_truncated": result.unknown.height > max_unknown,
        "warnings": list(result.warnings),
    }
