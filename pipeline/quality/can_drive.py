"""The CAN section of one drive's quality report, written beside its decoded messages by the `decode` stage
so that the quality stage reads decoded outputs only, never the raw drives.

`decode_drive(..., quality=True)` makes it from the decode's own read of the log: `FrameStreams` is handed
every chunk the decoder gets and keeps only what can_quality reads of it (per frame: t_ns and the payload's
byte count; the payload bytes only of (bus, id) streams whose DBC messages carry integrity roles), and
`can_quality_streams` computes the section from that once the decode is done. `can_quality_drive` is the
earlier two-pass way (read the whole log again, decode it again); both give the same JSON.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.atomic import write_json
from pipeline.core.startup import lazy_import
from pipeline.vehicle.dbcs import vehicle_dbcs
from pipeline.vehicle.signal_map import Vehicle

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

CAN_QUALITY = "can_quality.json"  # the CAN section of the data-quality report, made where the log is read

# Frames per timing table FrameStreams hands can_quality_streams (whole streams, at least two a table, so a
# table can be longer): the timing statistics' sorts and group-bys hold one such table at a time, not the
# log (measured on a 20 M-frame log of 15 streams: tables of 2.7 M frames, ~0.5 GB for the statistics).
TABLE_FRAMES = 1_000_000


def can_quality_drive(raw_dir: Path, vehicle: Vehicle, out_dir: Path, *, log_name: str = "can.log") -> dict:
    """The CAN section of a drive's quality report (rates, gaps, counters, checksums against the DBC) ->
    out_dir/can_quality.json, by reading and decoding the whole log again (two-pass; the decode stage
    uses decode_drive(..., quality=True), which gives the same JSON from its one read)."""
    from pipeline.dbc import decode_frames
    from pipeline.frames.read import read_frames
    from pipeline.quality import can_quality, stale_s_from_vehicle

    dbcs = vehicle_dbcs(vehicle)
    frames, report = read_frames(Path(raw_dir) / log_name)
    can = can_quality(frames, report, dbcs, stale_s_by_message=stale_s_from_vehicle(vehicle),
                      decoded=decode_frames(frames, dbcs))
    write_json(can, Path(out_dir) / CAN_QUALITY)
    return can


@dataclass
class _Part:
    """What FrameStreams keeps of one GroupedFrames part (or one frames table): groups g are rows
    ``bounds[g]:bounds[g+1]``, in file order within a group."""

    keys: list[tuple[str, int, bool]]
    bounds: np.ndarray
    t: np.ndarray  # int64
    nbytes: np.ndarray  # uint8, the payload's byte count
    dlc: np.ndarray | None  # uint8; None: the same as nbytes (candump)
    mats: dict[int, np.ndarray]  # group -> [n, width] uint8 payload (zero past nbytes), role streams only
    lines: dict[int, np.ndarray]  # group -> file positions, only where a (bus, id) has two keys in the part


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


class FrameStreams:
    """The CanStreams (pipeline.quality.can) of a log, collected from the chunks a decode reads.

    `add(item)` takes what decode_files hands its `on_chunk` (a list of GroupedFrames, or a frames table)
    and copies out what can_quality needs, so the chunk itself can go: t_ns and byte count of every frame
    (9 bytes a frame), and the payload bytes of the streams whose DBC messages (any with the stream's
    id on its bus) have counter, checksum or magic signals. Streams are put back in time order (stable,
    file order among equal times) when asked for, as read_frames' sorted table has them.
    """

    def __init__(self, dbcs: Any, *, table_frames: int | None = None) -> None:
        from pipeline.dbc.load import as_bus_dbcs

        self.dbcs = as_bus_dbcs(dbcs)
        self.table_frames = TABLE_FRAMES if table_frames is None else table_frames
        self.height = 0
        self._parts: list[_Part] = []
        self._widths: dict[tuple[str, int], int] = {}
        self._first: dict[tuple[str, int], tuple[int, int, bool]] = {}  # (t, file position, extended)
        self._rows = 0  # frames tables: file positions continue over the tables

    def _role_width(self, bus: str, fid: int) -> int:
        """Payload bytes to keep of a (bus, id) stream: 0 where no DBC message of that id has roles."""
        key = (bus, fid)
        if key not in self._widths:
            from pipeline.dbc.rules import RoleError, message_roles
            from pipeline.quality.can import role_width

            width = 0
            for d in self.dbcs.for_bus(bus):
                if not any(e.frame_id == fid for e in d.messages):  # the decoder's entries: no cantools parse
                    continue
                for m in d.db.messages:
                    if m.frame_id != fid:
                        continue
                    try:
                        roles = message_roles(m)
                    except RoleError:
                        continue
                    if roles.counter is not None or roles.checksum is not None or roles.constants:
                        width = max(width, role_width(m, int(m.length), roles))
            self._widths[key] = width
        return self._widths[key]

    def add(self, item: Any) -> None:
        """Keep what can_quality needs of one chunk: a list of GroupedFrames, or a frames table."""
        if isinstance(item, list):
            for p in item:
                self._add_grouped(p)
        else:
            self._add_table(item)

    def _add_grouped(self, p: Any) -> None:
        bounds = np.asarray(p.bounds, np.int64)
        n = int(bounds[-1])
        if n == 0:
            return
        nbytes = np.asarray(p.lens).astype(np.uint8)
        mats: dict[int, np.ndarray] = {}
        lines: dict[int, np.ndarray] = {}
        seen: dict[tuple[str, int], int] = {}
        for g, (bus, fid, ext) in enumerate(p.keys):
            a, b = int(bounds[g]), int(bounds[g + 1])
            t = p.t_ns[a:b]
            i = int(np.argmin(t))
            self._note_first((bus, int(fid)), int(t[i]), int(p.line[a + i]), bool(ext))
            width = self._role_width(bus, int(fid))
            if width:
                raw = _payload_bytes(None if p.views is None else p.views[a:b],
                                     None if p.mat is None else p.mat[a:b])
                mats[g] = _fit(raw, nbytes[a:b], width)
            k = (bus, int(fid))
            if k in seen:  # the same (bus, id) as standard and extended frames: merged by file position
                lines.setdefault(seen[k], np.array(p.line[int(bounds[seen[k]]) : int(bounds[seen[k] + 1])]))
                lines[g] = np.array(p.line[a:b])
            seen[k] = g
        self._parts.append(_Part(list(p.keys), bounds.copy(), np.array(p.t_ns, np.int64), nbytes, None,
                                 mats, lines))
        self.height += n

    def _add_table(self, frames: pl.DataFrame) -> None:
        from pipeline.dbc.decode import payload_buffers, payload_matrix

        if frames.height == 0:
            return
        g = (frames.select(pl.col("bus").fill_null(""), "id", "extended").with_row_index("row")
             .group_by("bus", "id", "extended", maintain_order=True).agg(pl.col("row"), pl.len().alias("n")))
        order = g["row"].explode().to_numpy().astype(np.intp)
        bounds = np.zeros(g.height + 1, np.int64)
        np.cumsum(g["n"].to_numpy(), out=bounds[1:])
        keys = [(b, int(i), bool(e)) for b, i, e in g.select("bus", "id", "extended").iter_rows()]
        starts, ends, vals = payload_buffers(frames["data"])
        nbytes = (ends - starts)[order].astype(np.uint8)
        t = frames["t_ns"].to_numpy()[order].astype(np.int64)
        line = order.astype(np.int64) + self._rows
        mats: dict[int, np.ndarray] = {}
        for k, (bus, fid, ext) in enumerate(keys):
            a, b = int(bounds[k]), int(bounds[k + 1])
            i = int(np.argmin(t[a:b]))
            self._note_first((bus, fid), int(t[a + i]), int(line[a + i]), ext)
            width = self._role_width(bus, fid)
            if width:
                rows = order[a:b]
                mats[k] = payload_matrix(starts[rows], ends[rows] - starts[rows], vals, width)
        by_id: dict[tuple[str, int], list[int]] = {}
        for k, (bus, fid, _) in enumerate(keys):
            by_id.setdefault((bus, fid), []).append(k)
        lines = {k: line[int(bounds[k]) : int(bounds[k + 1])]
                 for ks in by_id.values() if len(ks) > 1 for k in ks}
        dlc = frames["dlc"].to_numpy()[order].astype(np.uint8)
        self._parts.append(_Part(keys, bounds, t, nbytes, dlc, mats, lines))
        self.height += frames.height
        self._rows += frames.height

    def _note_first(self, key: tuple[str, int], t: int, line: int, ext: bool) -> None:
        cur = self._first.get(key)
        if cur is None or (t, line) < (cur[0], cur[1]):
            self._first[key] = (t, line, ext)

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

    def stream(self, bus: str, fid: int) -> tuple[np.ndarray, np.ndarray, Callable[[int], np.ndarray]]:
        """One (bus, id) stream in time order (stable over file order): t_ns, int64 byte counts,
        payload(width). Only for streams whose payload was kept (a DBC message of the id has roles)."""
        ts, ns, ms = [], [], []
        for part in self._parts:
            gs = [g for g, k in enumerate(part.keys) if k[0] == bus and k[1] == fid]
            if not gs:
                continue
            if any(g not in part.mats for g in gs):
                raise RuntimeError(f"{bus} 0x{fid:X}: payloads were not kept for its integrity checks")
            sl = [slice(int(part.bounds[g]), int(part.bounds[g + 1])) for g in gs]
            t = np.concatenate([part.t[s] for s in sl])
            nb = np.concatenate([part.nbytes[s] for s in sl])
            m = np.concatenate([part.mats[g] for g in gs])
            if len(gs) > 1:  # two keys (standard and extended) of one (bus, id): back to file order
                o = np.argsort(np.concatenate([part.lines[g] for g in gs]), kind="stable")
                t, nb, m = t[o], nb[o], m[o]
            ts.append(t)
            ns.append(nb)
            ms.append(m)
        t = np.concatenate(ts)
        lens = np.concatenate(ns).astype(np.int64)
        mat = np.concatenate(ms)
        if t.shape[0] > 1 and bool(np.any(t[1:] < t[:-1])):
            o = np.argsort(t, kind="stable")
            t, lens, mat = t[o], lens[o], mat[o]

        def payload(width: int) -> np.ndarray:
            """The first `width` payload bytes of the stream's frames (zero past each byte count)."""
            if width <= mat.shape[1]:
                return np.ascontiguousarray(mat[:, :width])
            if bool(np.any(lens > mat.shape[1])):
                raise RuntimeError(f"{bus} 0x{fid:X}: {width} payload bytes needed, {mat.shape[1]} kept")
            out = np.zeros((mat.shape[0], width), np.uint8)
            out[:, : mat.shape[1]] = mat
            return out

        return t, lens, payload

    def tables(self) -> Iterator[pl.DataFrame]:
        """t_ns, bus, id, extended, dlc and nbytes of every frame, in tables of whole (bus, id) streams of
        about `table_frames` rows (at least two streams each, unless there is only one table; a stream
        longer than that shares its table with one other), so the timing statistics' sorts and group-bys
        hold one such table at a time, not the log. Lets go of the kept parts: call it after stream()."""
        sizes: dict[tuple[str, int], int] = {}
        for part in self._parts:
            counts = np.diff(part.bounds)
            for (bus, fid, _), c in zip(part.keys, counts.tolist(), strict=True):
                sizes[(bus, fid)] = sizes.get((bus, fid), 0) + c
        batches: list[list[tuple[str, int]]] = [[]]
        rows = 0
        for key in sorted(sizes):
            if rows >= self.table_frames and len(batches[-1]) >= 2:
                batches.append([])
                rows = 0
            batches[-1].append(key)
            rows += sizes[key]
        if len(batches) > 1 and len(batches[-1]) < 2:
            batches[-2].extend(batches.pop())
        for batch in batches:
            yield self._table_of(set(batch))
        self._parts = []

    def _table_of(self, keys: set[tuple[str, int]]) -> pl.DataFrame:
        """The timing columns of the frames of the (bus, id) streams in `keys`, part by part."""
        t, fid, ext, nbytes, dlc, code = [], [], [], [], [], []
        names: dict[str, int] = {}
        for part in self._parts:
            for g, (bus, i, e) in enumerate(part.keys):
                if (bus, i) not in keys:
                    continue
                a, b = int(part.bounds[g]), int(part.bounds[g + 1])
                t.append(part.t[a:b])
                nbytes.append(part.nbytes[a:b])
                dlc.append(part.nbytes[a:b] if part.dlc is None else part.dlc[a:b])
                fid.append(np.full(b - a, i, np.uint32))
                ext.append(np.full(b - a, e, bool))
                code.append(np.full(b - a, names.setdefault(bus, len(names)), np.uint32))

        def cat(arrays: list[np.ndarray], dtype: type) -> np.ndarray:
            return np.concatenate(arrays) if arrays else np.zeros(0, dtype)

        codes = cat(code, np.uint32)
        del code
        bus = (pl.Series("bus", list(names), pl.String).gather(pl.Series(codes)) if codes.size
               else pl.Series("bus", [], pl.String))
        schema = {"t_ns": pl.Int64, "bus": pl.String, "id": pl.UInt32, "extended": pl.Boolean,
                  "dlc": pl.UInt8, "nbytes": pl.UInt8}
        return pl.DataFrame({"t_ns": cat(t, np.int64), "bus": bus, "id": cat(fid, np.uint32),
                             "extended": cat(ext, np.bool_), "dlc": cat(dlc, np.uint8),
                             "nbytes": cat(nbytes, np.uint8)}, schema=schema)


def decode_drive_with_quality(raw_dir: Path, vehicle: Vehicle, out_dir: Path, *, log_name: str = "can.log",
                              chunk_frames: int | None = None) -> dict:
    """What `decode@` runs: the drive decoded (pipeline.ingest.drive) and its CAN quality section written to
    out_dir/can_quality.json from the frames of that same read (FrameStreams), so the log is read once;
    the same JSON as `can_quality_drive`, which reads it a second time. Returns the decode report."""
    from pipeline.ingest.decode_files import DEFAULT_CHUNK_FRAMES
    from pipeline.ingest.drive import decode_drive_outcome
    from pipeline.quality.can import can_quality_streams, stale_s_from_vehicle

    dbcs = vehicle_dbcs(vehicle)
    streams = FrameStreams(dbcs)
    report, outcome = decode_drive_outcome(
        raw_dir, vehicle, out_dir, log_name=log_name, dbcs=dbcs, on_chunk=streams.add,
        chunk_frames=DEFAULT_CHUNK_FRAMES if chunk_frames is None else chunk_frames)
    can = can_quality_streams(streams, outcome.reports, dbcs, decoded=outcome.totals,
                              stale_s_by_message=stale_s_from_vehicle(vehicle))
    write_json(can, Path(out_dir) / CAN_QUALITY)
    return report
