"""The CAN quality section of a log read in chunks, from bounded state per (bus, id) stream.

`ChunkedStreams.add(chunk)` is handed every chunk the decode reads (decode_files' `on_chunk`: a list of
GroupedFrames, or a frames table) and folds each stream's frames of it, in time order, into running
statistics, so the chunk can go; can_quality_streams then reads the section off them (the same JSON as
from the whole frames table). Per stream it holds counts, first/last time, DLCs, short/long frames, gaps
(count, longest, the first MAX_LISTED), checksum and magic failures (counts, the first MAX_LISTED), and for
a rolling counter its last value plus histograms of (step, period) pairs and of positive periods: the
wrap recovery needs the stream's exact median period, known only at the end. Those grow with the distinct
periods at the log's timestamp resolution (a few thousand per stream for a µs candump log with 2 %
jitter), not with its frames. The one state per frame is each stream's periods, zstd-compressed in memory
(~2 bytes a frame): polars' period mean and jitter (a sequential Welford update) are reproduced to the last
bit only from every period in order; they are read back one stream at a time at the end.

A stream whose frames in a later chunk are earlier in time than its frames of an earlier one (the chunks
disagree with the time order), or one that can_quality resolves to another message than the one checked
while reading, is recomputed from a second read of the log (`reread`), that stream alone.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.quality.can import (
    StreamPlan,
    checksum_failures,
    checksum_section,
    counter_rows,
    counter_section,
    counter_steps,
    magic_mismatches,
    magic_section,
    role_width,
    stream_plan,
)
from pipeline.quality.common import MAX_LISTED

pa = lazy_import("pyarrow")
pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

_CODEC_LEVEL = 1  # zstd level of the kept periods (level 3 saves no bytes on them, measured)


@dataclass
class _Piece:
    """One key's frames of one part of a chunk, in file order; `payload(width)` gives their bytes."""

    key: tuple[str, int, bool]
    t: np.ndarray
    line: np.ndarray
    nbytes: np.ndarray
    dlc: np.ndarray
    payload: Callable[[int], np.ndarray]


@dataclass
class _Run:
    """A stream's frames of one chunk in time order (stable over file order)."""

    t: np.ndarray  # int64
    line: np.ndarray  # int64 file positions
    lens: np.ndarray  # int64 payload byte counts
    dlc: np.ndarray  # uint8
    ext: np.ndarray  # bool
    mat: np.ndarray | None  # [n, width] uint8, zero past each byte count (streams with integrity roles)


def _payload_bytes(views: np.ndarray | None, mat: np.ndarray | None) -> np.ndarray:
    """[n, w] uint8 payload bytes of GroupedFrames rows: 8-byte words, inline Arrow views, or a matrix."""
    if views is not None:
        if views.ndim == 1:
            return np.ascontiguousarray(views).view(np.uint8).reshape(-1, 8)
        return np.ascontiguousarray(views).view(np.uint8).reshape(-1, 16)[:, 4:16]
    assert mat is not None
    return mat


def _fit(mat: np.ndarray, nbytes: np.ndarray, width: int) -> np.ndarray:
    """A contiguous copy of the first `width` bytes of each row, zero past the row's byte count."""
    out = np.zeros((mat.shape[0], width), np.uint8)
    w = min(width, mat.shape[1])
    out[:, :w] = mat[:, :w]
    out[np.arange(width)[None, :] >= nbytes[:, None].astype(np.int64)] = 0
    return out


def _grouped_pieces(p: Any) -> Iterator[_Piece]:
    """The pieces of one GroupedFrames part (pipeline.frames.candump_groups)."""
    bounds = np.asarray(p.bounds, np.int64)
    for g, key in enumerate(p.keys):
        a, b = int(bounds[g]), int(bounds[g + 1])
        if a == b:
            continue
        nbytes = np.asarray(p.lens[a:b]).astype(np.uint8)

        def payload(width: int, a: int = a, b: int = b, nbytes: np.ndarray = nbytes) -> np.ndarray:
            raw = _payload_bytes(None if p.views is None else p.views[a:b],
                                 None if p.mat is None else p.mat[a:b])
            return _fit(raw, nbytes, width)

        yield _Piece((key[0], int(key[1]), bool(key[2])), np.asarray(p.t_ns[a:b], np.int64),
                     np.asarray(p.line[a:b], np.int64), nbytes, nbytes, payload)


def _table_pieces(frames: pl.DataFrame, first_row: int) -> Iterator[_Piece]:
    """The pieces of a frames table (pipeline.frames.schema); file positions start at `first_row`."""
    from pipeline.dbc.decode import payload_buffers, payload_matrix

    g = (frames.select(pl.col("bus").fill_null(""), "id", "extended").with_row_index("row")
         .group_by("bus", "id", "extended", maintain_order=True).agg(pl.col("row"), pl.len().alias("n")))
    order = g["row"].explode().to_numpy().astype(np.intp)
    bounds = np.zeros(g.height + 1, np.int64)
    np.cumsum(g["n"].to_numpy(), out=bounds[1:])
    starts, ends, vals = payload_buffers(frames["data"])
    t_all, dlc_all = frames["t_ns"].to_numpy(), frames["dlc"].to_numpy()
    for k, (bus, fid, ext) in enumerate(g.select("bus", "id", "extended").iter_rows()):
        r = order[bounds[k] : bounds[k + 1]]
        lens = ends[r] - starts[r]

        def payload(width: int, r: np.ndarray = r, lens: np.ndarray = lens) -> np.ndarray:
            return payload_matrix(starts[r], lens, vals, width)

        yield _Piece((bus, int(fid), bool(ext)), t_all[r].astype(np.int64), r.astype(np.int64) + first_row,
                     lens.astype(np.uint8), dlc_all[r].astype(np.uint8), payload)


def _run_of(pieces: list[_Piece], width: int) -> _Run:
    """One stream's pieces of a chunk as a run in time order, stable over file order."""
    def cat(arrays: list[np.ndarray]) -> np.ndarray:
        return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)

    t, line = cat([p.t for p in pieces]), cat([p.line for p in pieces])
    run = _Run(t, line, cat([p.nbytes for p in pieces]).astype(np.int64), cat([p.dlc for p in pieces]),
               cat([np.full(p.t.shape[0], p.key[2]) for p in pieces]),
               cat([p.payload(width) for p in pieces]) if width else None)
    return _sorted_run(run, several=len({p.key for p in pieces}) > 1)


def _sorted_run(run: _Run, *, several: bool) -> _Run:
    """`run` in time order, file order among equal times (`several`: keys, whose pieces interleave in the
    file; the pieces of one key come in file order)."""
    t = run.t
    if several:
        order = np.lexsort((run.line, t))
    elif t.shape[0] > 1 and bool(np.any(t[1:] < t[:-1])):
        order = np.argsort(t, kind="stable")
    else:
        return run
    return _Run(t[order], run.line[order], run.lens[order], run.dlc[order], run.ext[order],
                None if run.mat is None else run.mat[order])


def _count_into(keys: np.ndarray, counts: np.ndarray, new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A histogram (sorted distinct int64 `keys`, their `counts`) with the values `new` added (no re-sort
    of what it held: the new distinct values are inserted where they belong)."""
    u, c = np.unique(new, return_counts=True)
    at = np.searchsorted(keys, u)
    hit = at < keys.size
    hit[hit] = keys[at[hit]] == u[hit]
    counts = counts.copy()
    counts[at[hit]] += c[hit]
    return np.insert(keys, at[~hit], u[~hit]), np.insert(counts, at[~hit], c[~hit])


def _count_pairs(held: np.ndarray, counts: np.ndarray, wide: bool, d: np.ndarray, dt: np.ndarray,
                 modulus: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """A histogram of (counter step, period) pairs with the frames' steps `d` and periods `dt` added:
    `held` is sorted distinct int64 keys dt * modulus + d while that cannot overflow (counters of up to 20
    bits, periods under 73 min), else (`wide`) distinct [k, 2] rows (d, dt); `counts` per key or row."""
    if not wide and modulus <= 2**20 and int(dt.max(initial=0)) < 2**42:
        keys, counts = _count_into(held, counts, dt * modulus + d)
        return keys, counts, False
    rows = held if wide else np.stack([held % modulus, held // modulus], axis=1)
    rows, inv = np.unique(np.concatenate([rows, np.stack([d, dt], axis=1)]), axis=0, return_inverse=True)
    weights = np.concatenate([counts, np.ones(d.size, np.int64)]).astype(np.float64)
    return rows, np.bincount(inv.ravel(), weights=weights, minlength=rows.shape[0]).astype(np.int64), True


def _pair_columns(held: np.ndarray, wide: bool, modulus: int) -> tuple[np.ndarray, np.ndarray]:
    """(d, dt) of a _count_pairs histogram's keys or rows."""
    return (held[:, 0], held[:, 1]) if wide else (held % modulus, held // modulus)


def _first_above(kept: tuple[np.ndarray, np.ndarray], dt: np.ndarray, t: np.ndarray, limit: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Keep (period, time) of the frames fewer than `limit` earlier frames match or exceed in period:
    `kept` from the earlier frames, then the new ones (`dt`, `t`, in time order). For every threshold, the
    `limit` earliest frames whose period reaches it are kept; about limit x ln(frames) are, for periods in
    no particular order. Whole columns, in blocks of 1024 candidates (the threshold rises between blocks)."""
    kdt, kt = kept
    while dt.size:
        if kdt.size >= limit:  # the limit-th longest kept period: a frame must exceed it
            above = dt > np.partition(kdt, kdt.size - limit)[kdt.size - limit]
            dt, t = dt[above], t[above]
            if not dt.size:
                break
        bd, bt = dt[:1024], t[:1024]
        earlier = np.tril(bd[None, :] >= bd[:, None], k=-1).sum(axis=1)  # in the block, before the frame
        keep = (kdt[None, :] >= bd[:, None]).sum(axis=1) + earlier < limit
        kdt, kt = np.concatenate([kdt, bd[keep]]), np.concatenate([kt, bt[keep]])
        dt, t = dt[1024:], t[1024:]
    return kdt, kt


def _pack(dt: np.ndarray) -> tuple[bytes, int, bool]:
    """int64 periods (ns) zstd-compressed, as int32 µs where they all are whole µs that fit (candump:
    ~1.4 bytes a period, against ~2.1 as int64 ns): (bytes, count, as µs)."""
    codec = pa.Codec("zstd", compression_level=_CODEC_LEVEL)
    us = dt // 1000
    if bool(np.all(us * 1000 == dt)) and int(us.min()) >= -(2**31) and int(us.max()) < 2**31:
        return codec.compress(us.astype(np.int32), asbytes=True), int(dt.size), True
    return codec.compress(np.ascontiguousarray(dt, np.int64), asbytes=True), int(dt.size), False


def _unpack(data: bytes, n: int, as_us: bool) -> np.ndarray:
    """The int64 periods (ns) of a _pack'ed block."""
    codec = pa.Codec("zstd", compression_level=_CODEC_LEVEL)
    if as_us:
        return np.frombuffer(codec.decompress(data, decompressed_size=4 * n, asbytes=True), np.int32
                             ).astype(np.int64) * 1000
    return np.frombuffer(codec.decompress(data, decompressed_size=8 * n, asbytes=True), np.int64).copy()


def _take_first(listed: list[int], t: np.ndarray) -> list[int]:
    """`listed` extended by the times `t` (later ones) up to MAX_LISTED."""
    room = MAX_LISTED - len(listed)
    return listed + t[:room].tolist() if room > 0 else listed


class _Counter:
    """A rolling counter's checks over the runs of one stream: what counter_section needs at the end."""

    def __init__(self, msg: Any, name: str) -> None:
        from pipeline.dbc.rules import counter_modulus

        self.msg, self.name = msg, name
        self.modulus = counter_modulus(msg.get_signal_by_name(name))
        self.checked = 0
        self.prev: tuple[int, int] | None = None  # (value, t) of the last covered frame
        self.periods = np.zeros(0, np.int64), np.zeros(0, np.int64)  # positive periods -> count
        self.pairs = np.zeros(0, np.int64), np.zeros(0, np.int64), False  # (d, dt) -> count, _count_pairs
        self.sure: list[int] = []  # the first times of steps d >= 2: jumps whatever the period
        # steps d = 0 and 1 are jumps where the period shows whole wraps, i.e. above a period threshold
        # known at the end: per d, (period, time) of the frames that may be among the first jumps
        self.maybe = {d: (np.zeros(0, np.int64), np.zeros(0, np.int64)) for d in (0, 1)}

    def add(self, run: _Run) -> None:
        c, tc = counter_rows(run.mat, run.lens, run.t, self.msg, self.name)
        self.checked += int(c.size)
        if c.size == 0 or self.modulus < 2:
            return
        if self.prev is not None:
            c = np.concatenate([np.array([self.prev[0]], np.int64), c])
            tc = np.concatenate([np.array([self.prev[1]], np.int64), tc])
        self.prev = (int(c[-1]), int(tc[-1]))
        if c.size < 2:
            return
        d, dt, tj = np.mod(np.diff(c), self.modulus), np.diff(tc), tc[1:]
        self.periods = _count_into(*self.periods, dt[dt > 0])
        self.pairs = _count_pairs(*self.pairs, d, dt, self.modulus)
        self.sure = _take_first(self.sure, tj[d >= 2])
        for k in (0, 1):
            m = d == k
            self.maybe[k] = _first_above(self.maybe[k], dt[m], tj[m], MAX_LISTED)

    def median_period(self) -> float:
        """np.median of the positive periods, from their histogram (0.0: none)."""
        vals, counts = self.periods
        m = int(counts.sum())
        if m == 0:
            return 0.0
        cum = np.cumsum(counts)
        mid = np.searchsorted(cum, [(m - 1) // 2, m // 2], side="right")
        return float(np.mean(vals[mid] if m % 2 == 0 else vals[mid[1:]]))

    def section(self) -> dict[str, Any]:
        jumps = lost = repeats = 0
        first: list[int] = []
        if self.checked > 1 and self.modulus >= 2:
            period = self.median_period()
            held, n, wide = self.pairs
            d, dt = _pair_columns(held, wide, self.modulus)
            d_eff = counter_steps(d, dt, period, self.modulus)
            jump = d_eff >= 2
            jumps, repeats = int(n[jump].sum()), int(n[d_eff == 0].sum())
            lost = int(((d_eff[jump] - 1) * n[jump]).sum())
            late = [t for k, (mdt, mt) in self.maybe.items()
                    for t in mt[counter_steps(np.full(mdt.size, k, np.int64), mdt, period, self.modulus) >= 2]
                    .tolist()]
            first = sorted([*self.sure, *late])[:MAX_LISTED]
        return counter_section(self.name, self.modulus, self.checked, jumps, lost, repeats, first)


@dataclass
class _Failures:
    """Frames checked, failures and the first failures' times of a checksum or magic check."""

    checked: int = 0
    failures: int = 0
    first: list[int] = field(default_factory=list)

    def add(self, t: np.ndarray, full: np.ndarray, bad: np.ndarray) -> None:
        self.checked += int(np.count_nonzero(full))
        self.failures += int(np.count_nonzero(bad))
        if len(self.first) < MAX_LISTED:
            self.first = _take_first(self.first, t[full][bad])


class _Stream:
    """The running statistics of one (bus, id) stream, checked against `plan` (None: an unknown id)."""

    def __init__(self, plan: StreamPlan | None) -> None:
        from pipeline.dbc.rules import RoleError, message_roles

        self.plan = plan
        self.n = 0
        self.first_t: int | None = None
        self.last_t: int | None = None
        self.disordered = False
        self.dlcs: set[int] = set()
        self.periods: list[tuple[bytes, int, bool]] = []  # _pack'ed blocks of the periods
        self.short = self.long = self.gaps = 0
        self.longest_gap_ns: int | None = None
        self.gap_start: list[int] = []
        self.gap_end: list[int] = []
        self.roles = self.counter = self.checksum = self.magic = None
        self.width = 0
        if plan is None:
            return
        try:
            roles = message_roles(plan.msg)
        except RoleError:
            return
        if roles.counter is None and roles.checksum is None and not roles.constants:
            return
        self.roles, self.width = roles, role_width(plan.msg, plan.length, roles)
        self.counter = _Counter(plan.msg, roles.counter) if roles.counter is not None else None
        self.checksum = _Failures() if roles.checksum is not None and roles.checksum_algorithm else None
        self.magic = _Failures() if roles.constants else None

    def add(self, run: _Run) -> None:
        """Fold a run in (its frames no earlier than the ones before; else the stream is `disordered`)."""
        if self.disordered:
            return
        t = run.t
        if self.last_t is not None and int(t[0]) < self.last_t:
            self.disordered = True
            return
        dt = np.diff(t) if self.last_t is None else np.diff(t, prepend=np.int64(self.last_t))
        self.first_t = int(t[0]) if self.first_t is None else self.first_t
        self.last_t = int(t[-1])
        self.n += int(t.shape[0])
        self.dlcs.update(np.unique(run.dlc).tolist())
        if dt.size:
            self.periods.append(_pack(dt))
        plan = self.plan
        if plan is None:
            return
        self.short += int(np.count_nonzero(run.lens < plan.length))
        self.long += int(np.count_nonzero(run.lens > plan.length))
        if plan.stale_ns is not None and dt.size:
            at = t[t.shape[0] - dt.size :]  # the frame each period ends at
            gap = dt > plan.stale_ns
            if gap.any():
                self.gaps += int(np.count_nonzero(gap))
                longest = int(dt[gap].max())
                self.longest_gap_ns = max(longest, self.longest_gap_ns or longest)
                self.gap_start = _take_first(self.gap_start, at[gap] - dt[gap])
                self.gap_end = _take_first(self.gap_end, at[gap])
        if self.roles is not None:
            self._add_checks(run)

    def _add_checks(self, run: _Run) -> None:
        plan, roles, mat = self.plan, self.roles, run.mat
        assert plan is not None and mat is not None
        if self.counter is not None:
            self.counter.add(run)
        if self.checksum is not None:
            self.checksum.add(run.t, *checksum_failures(mat, run.lens, plan.msg, plan.length, roles))
        if self.magic is not None:
            self.magic.add(run.t, *magic_mismatches(mat, run.lens, plan.msg, plan.length, roles))

    def all_periods(self) -> np.ndarray:
        """Every period of the stream in time order (int64 ns)."""
        parts = [_unpack(*p) for p in self.periods]
        return np.concatenate(parts) if parts else np.zeros(0, np.int64)

    def integrity(self, assumed: bool) -> dict[str, Any]:
        """The stream's counter, checksum and magic entries, as _integrity gives them."""
        roles = self.roles
        return {
            "counter": self.counter.section() if self.counter is not None else None,
            "checksum": (checksum_section(roles, assumed, self.checksum.checked, self.checksum.failures,
                                          self.checksum.first) if self.checksum is not None else None),
            "magic": (magic_section(roles, self.magic.checked, self.magic.failures, self.magic.first)
                      if self.magic is not None else None),
        }


def period_stats(periods: np.ndarray, *, alone: bool) -> tuple[float | None, float | None]:
    """(period_ms, jitter_ms) of one stream as frame_stats gives them (polars' grouped mean and std of its
    periods in time order), with ~25 bytes a period held while polars runs. Computed beside a two-row
    stand-in group unless the log has only this one stream (`alone`): polars rounds the std of a lone
    group differently (1 ulp), and frame_stats' tables hold two streams or more."""
    dt = pl.concat([pl.Series("dt_ns", [None], pl.Int64), pl.Series("dt_ns", periods, pl.Int64)])
    frame = pl.DataFrame({"g": np.zeros(dt.len(), np.uint32), "dt_ns": dt})
    if not alone:
        frame = pl.concat([frame, pl.DataFrame({"g": [1, 1], "dt_ns": [None, 0]}, schema=frame.schema)])
    out = frame.group_by("g", maintain_order=True).agg(
        (pl.col("dt_ns").mean() / 1e6).alias("period_ms"), (pl.col("dt_ns").std() / 1e6).alias("jitter_ms"))
    return out["period_ms"][0], out["jitter_ms"][0]


class ChunkedStreams:
    """The CanStreams (pipeline.quality.can) of a log read in chunks, as running statistics per stream.

    `dbcs`, `j1939`: as the decode resolves messages; `stale_s_by_message`: as can_quality_streams gets it;
    `reread()`: the log's chunks once more, as `add` got them (only for the rare streams named in the
    module docstring; None: such a stream raises)."""

    def __init__(self, dbcs: Any, *, stale_s_by_message: Mapping[str, float] | None = None,
                 j1939: bool = False, reread: Callable[[], Iterable[Any]] | None = None) -> None:
        from pipeline.dbc.load import as_bus_dbcs

        self.dbcs = as_bus_dbcs(dbcs)
        self.j1939 = j1939
        self.stale_by = dict(stale_s_by_message or {})
        self.reread = reread
        self.height = 0
        self.recomputed: list[tuple[str, int]] = []  # streams recomputed from the second read
        self._rows = 0  # frames tables: file positions continue over the tables
        self._streams: dict[tuple[str, int], _Stream] = {}
        self._first: dict[tuple[str, int], tuple[int, int, bool]] = {}  # (t, file position, extended)
        self._lookups: dict[str, Any] = {}

    def _pieces(self, item: Any) -> Iterator[_Piece]:
        if isinstance(item, list):
            for p in item:
                yield from _grouped_pieces(p)
        elif item.height:
            first = self._rows
            self._rows += item.height
            yield from _table_pieces(item, first)

    @staticmethod
    def _by_stream(pieces: Iterable[_Piece]) -> dict[tuple[str, int], list[_Piece]]:
        out: dict[tuple[str, int], list[_Piece]] = {}
        for p in pieces:
            out.setdefault((p.key[0], p.key[1]), []).append(p)
        return out

    def add(self, item: Any) -> None:
        """Fold one chunk in: a list of GroupedFrames, or a frames table."""
        for key, pieces in self._by_stream(self._pieces(item)).items():
            st = self._streams.get(key)
            if st is None:
                first = min(pieces, key=lambda p: (int(p.t.min()), int(p.line[np.argmin(p.t)])))
                st = self._streams[key] = _Stream(self._plan(*key, first.key[2]))
            run = _run_of(pieces, st.width)
            self._note_first(key, (int(run.t[0]), int(run.line[0]), bool(run.ext[0])))
            self.height += int(run.t.shape[0])
            st.add(run)

    def _plan(self, bus: str, fid: int, ext: bool) -> StreamPlan | None:
        """The plan can_quality will check the stream against, as far as the reading can tell: the
        decoder's message for the id, if it is the message's own id (not a J1939 PGN match)."""
        from pipeline.dbc.load import MessageLookup

        if bus not in self._lookups:
            self._lookups[bus] = MessageLookup(self.dbcs.for_bus(bus), j1939=self.j1939, bus=bus)
        flag = ext or fid > 0x7FF
        hit = self._lookups[bus].find(fid, flag)
        if hit is None:
            return None
        dbc, msg = hit
        try:
            plan = msg.plan()
        except ValueError:
            return None
        if int(plan.frame_id) != fid or bool(plan.extended) != flag:
            return None
        return stream_plan(SimpleNamespace(name=plan.name, plan=plan, dbc=dbc), self.stale_by)

    def _note_first(self, key: tuple[str, int], first: tuple[int, int, bool]) -> None:
        cur = self._first.get(key)
        if cur is None or first[:2] < cur[:2]:
            self._first[key] = first

    def buses(self) -> list[str]:
        """The buses of the log, sorted."""
        return sorted({bus for bus, _ in self._first})

    def first_extended(self) -> pl.DataFrame:
        """Per (bus, id), sorted: `extended` of its first frame in time order (file order among ties)."""
        keys = sorted(self._first)
        return pl.DataFrame(
            {"bus": [b for b, _ in keys], "id": [i for _, i in keys],
             "extended": [self._first[k][2] for k in keys]},
            schema={"bus": pl.String, "id": pl.UInt32, "extended": pl.Boolean},
        )

    def finish(self, plans: Mapping[tuple[str, int], StreamPlan]) -> None:
        """Check every stream against the plan can_quality resolved for it; recompute the ones that were
        checked against another, or whose chunks went back in time, from a second read of the log."""
        redo = {key: plans.get(key) for key, st in self._streams.items()
                if st.disordered or not (st.plan.same(plans.get(key)) if st.plan is not None
                                         else plans.get(key) is None)}
        if not redo:
            return
        if self.reread is None:
            raise RuntimeError(f"streams {sorted(redo)} need a second read of the log, and none was given")
        runs: dict[tuple[str, int], list[_Run]] = {key: [] for key in redo}
        fresh = {key: _Stream(plan) for key, plan in redo.items()}
        rows, self._rows = self._rows, 0
        for item in self.reread():
            for key, pieces in self._by_stream(self._pieces(item)).items():
                if key in runs:
                    runs[key].append(_run_of(pieces, fresh[key].width))
        self._rows = rows
        for key, parts in runs.items():
            cols = (np.concatenate([getattr(r, f) for r in parts])
                    for f in ("t", "line", "lens", "dlc", "ext"))
            whole = _Run(*cols, np.concatenate([r.mat for r in parts]) if fresh[key].width else None)
            fresh[key].add(_sorted_run(whole, several=True))
            self._streams[key] = fresh[key]
        self.recomputed = sorted(redo)

    def integrity(self, bus: str, fid: int, msg: Any, length: int, roles: Any, assumed: bool
                  ) -> dict[str, Any]:
        """The counter, checksum and magic entries of a stream (checked against its plan, see finish)."""
        return self._streams[(bus, fid)].integrity(assumed)

    def timing_rows(self, keys: pl.DataFrame) -> list[dict[str, Any]]:
        """Per (bus, id), sorted: frame_stats' and _per_id_timing's columns, joined with `keys` (the
        resolved streams' message, length, cycle_ms, stale_s, stale_ns)."""
        info = {(r["bus"], r["id"]): r for r in keys.iter_rows(named=True)}
        blank = dict.fromkeys(("message", "length", "cycle_ms", "stale_s", "stale_ns"))
        from pipeline.ingest.inspect import rate_hz_expr

        alone = len(self._streams) == 1
        order = sorted(self._streams)
        spans = pl.DataFrame({"frames": [self._streams[k].n for k in order],
                              "first_ns": [self._streams[k].first_t for k in order],
                              "last_ns": [self._streams[k].last_t for k in order]},
                             schema={"frames": pl.UInt32, "first_ns": pl.Int64, "last_ns": pl.Int64})
        rates = spans.select(rate_hz_expr().alias("rate_hz"))["rate_hz"].to_list()
        out = []
        for key, rate in zip(order, rates, strict=True):
            st = self._streams[key]
            period_ms, jitter_ms = period_stats(st.all_periods(), alone=alone)
            row = {"bus": key[0], "id": key[1], "extended": self._first[key][2], "frames": st.n,
                   "rate_hz": rate, "period_ms": period_ms, "jitter_ms": jitter_ms, "dlcs": sorted(st.dlcs),
                   "short": st.short, "long": st.long, "first_ns": st.first_t, "last_ns": st.last_t,
                   "gaps": st.gaps, "longest_gap_ns": st.longest_gap_ns, "gap_start_ns": st.gap_start,
                   "gap_end_ns": st.gap_end}
            out.append({**row, **{k: info.get(key, blank)[k] for k in blank}})
        return out
