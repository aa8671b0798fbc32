"""Decode recordings to per-message Parquet: read every input, decode with the DBCs, write atomically.

This is what `n2c decode` and the DVC `decode` stage run; it returns the decode summary and the
readers' parse reports so the caller (CLI, quality report) can show what was skipped.

Candump logs are read, decoded and written in chunks of `chunk_frames` frames, so memory is bounded by
the chunk, not by the recording: while one chunk is decoded (and its messages' rows appended to their
Parquet writers, in row groups of a fixed size) the next one is read in a background thread. Other
formats are read whole. The files are the same bytes as from one whole-recording decode: same rows in
the same order, same row groups, metadata and counts (frames are stable-sorted by time per input as
`read_frames` does; a message whose chunks overlap in time is re-sorted when its file is finished), and
nothing is renamed into place before the last chunk is done.

While decoding, frames are also counted per (bus, id, extended, payload length) (`FrameCounts`, over
whole columns, accumulated over chunks), so `fit_warnings` can tell where the DBCs and the log do not fit:
a DBC that matches no ID of the log, a DBC given for a bus the log does not have, a message whose DLC
differs from the DBC's length in most of its frames. They come back as `DecodeOutcome.warnings` and in
the summary's `warnings` list.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.core.startup import lazy_import
from pipeline.frames.schema import ParseReport

if TYPE_CHECKING:
    from pipeline.dbc.load import BusDbcs

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

# Frames per chunk of a candump log: peak memory grows with the chunk, not the file (at most two chunks are
# alive: the one decoded and the one read ahead). Output bytes do not depend on it (dbc.write row groups).
# decode@ one-pass peak RSS, KIA log (bench.decode_memory_bench): ~400 MB at 500 k frames a chunk, ~510 MB
# at 1 M; 250 k saves ~40 MB more but decodes ~25 % slower (per-chunk overhead).
DEFAULT_CHUNK_FRAMES = 500_000

# A message gets a DLC warning where more than this share of its frames has a length other than the DBC's.
DLC_MAJORITY = 0.5


@dataclass
class DecodeOutcome:
    """What a decode run did: frames read, the decoder's summary_dict, and one ParseReport per input.

    `warnings` are fit_warnings' lines (DBC and log do not fit); the summary's `warnings` list holds the
    decoder's warnings followed by these. `totals` are the decoder's running totals (pipeline.dbc.decode).
    """

    frames: int
    summary: dict
    reports: list[ParseReport]
    written: dict[str, Path]
    warnings: list[str] = field(default_factory=list)
    totals: Any = None  # the decoder's DecodeTotals (what can_quality_streams takes as `decoded`)


class FrameCounts:
    """Frames per (bus, id, extended, payload length), added up over the tables or chunks of a recording.

    Counting runs over whole columns (a polars group-by, or one numpy bincount per key of grouped candump
    frames); Python only loops over the distinct keys. The length is the payload's byte count, which is what
    the decoder compares with the DBC's message length (a null payload counts as 0 bytes, as it decodes).
    """

    def __init__(self) -> None:
        self.counts: dict[tuple[str, int, bool, int], int] = {}

    def _add(self, key: tuple[str, int, bool, int], n: int) -> None:
        self.counts[key] = self.counts.get(key, 0) + n

    def add_frames(self, frames: pl.DataFrame) -> None:
        """Count a frames table (pipeline.frames.schema)."""
        if frames.height == 0:
            return
        g = (
            frames.select(
                pl.col("bus").cast(pl.String).fill_null(""),
                pl.col("id").cast(pl.Int64),
                pl.col("extended").cast(pl.Boolean),
                pl.col("data").cast(pl.Binary).bin.size().fill_null(0).cast(pl.Int64).alias("len"),
            )
            .group_by("bus", "id", "extended", "len")
            .agg(pl.len().alias("n"))
        )
        for bus, fid, ext, ln, n in g.iter_rows():
            self._add((bus, int(fid), bool(ext), int(ln)), int(n))

    def add_grouped(self, parts: Iterable[Any]) -> None:
        """Count frames the candump reader grouped by key (pipeline.frames.candump.GroupedFrames)."""
        for p in parts:
            bounds = np.asarray(p.bounds, dtype=np.int64)
            for g, (bus, fid, ext) in enumerate(p.keys):  # one bincount per key over its (contiguous) frames
                hist = np.bincount(p.lens[bounds[g] : bounds[g + 1]])
                for ln in np.flatnonzero(hist):
                    self._add((str(bus), int(fid), bool(ext), int(ln)), int(hist[ln]))

    def __len__(self) -> int:
        return len(self.counts)


def _bus_names(buses: Iterable[str]) -> str:
    return ", ".join(b if b else "''" for b in sorted(buses))


def fit_warnings(counts: FrameCounts | Mapping[tuple[str, int, bool, int], int], dbcs: BusDbcs, *,
                 source: str, j1939: bool = False) -> list[str]:
    """One-line warnings where the DBCs and a log do not fit (no printing; empty when they fit).

    `counts`: frames per (bus, id, extended, payload length), e.g. a FrameCounts; `dbcs`: the BusDbcs the
    log is decoded with; `source`: the log's name as the warnings show it. Ids resolve as the decoder
    resolves them (extended flag or id above 0x7FF; with `j1939`, extended ids also by PGN). Warns about:

    * a bus a DBC is given for that the log does not have:
      ``can2=dbc/x.dbc: bus can2 is not in can.log (buses: can0, can1)``;
    * a DBC that defines none of the IDs seen on its buses (for a DBC given for every bus: all buses):
      ``dbc/x.dbc matches none of the 13 IDs in can.log (bus can0): wrong DBC for this log?``;
    * a message whose payload length differs from the DBC's in more than half of its frames (per bus):
      ``ESP12 (0x220, can0): DLC 6 in 14,980 of 14,980 frames, DBC says 8; shorter frames are not decoded``.
    A log without frames gets no warnings.
    """
    from pipeline.dbc.load import ALL_BUSES, MessageLookup

    table = counts.counts if isinstance(counts, FrameCounts) else counts
    frames_per_key: dict[tuple[str, int, bool], dict[int, int]] = {}
    for (bus, fid, ext, ln), n in table.items():
        if n > 0:
            per = frames_per_key.setdefault((bus, int(fid), bool(ext)), {})
            per[int(ln)] = per.get(int(ln), 0) + int(n)
    if not frames_per_key:
        return []
    keys_by_bus: dict[str, list[tuple[int, bool]]] = {}
    for bus, fid, ext in sorted(frames_per_key):
        keys_by_bus.setdefault(bus, []).append((fid, ext))
    log_buses = sorted(keys_by_bus)
    out: list[str] = []

    # a DBC given for a bus the log does not have
    present = f"bus{'es' if len(log_buses) > 1 else ''}: {_bus_names(log_buses)}"
    for bus, given in dbcs.by_bus.items():
        if bus != ALL_BUSES and bus not in keys_by_bus:
            out.extend(f"{bus}={d.path}: bus {bus} is not in {source} ({present})" for d in given)

    # a DBC that defines none of the IDs on its buses
    for bus, given in dbcs.by_bus.items():
        buses = log_buses if bus == ALL_BUSES else [bus] if bus in keys_by_bus else []
        if not buses:
            continue
        for d in given:
            ids = [(b, fid, ext) for b in buses for fid, ext in keys_by_bus[b]]
            own = {b: MessageLookup([d], j1939=j1939, bus=b) for b in buses}
            if not any(own[b].find(fid, ext or fid > 0x7FF) is not None for b, fid, ext in ids):
                what = (f"matches none of the {len(ids):,} IDs" if len(ids) > 1
                        else "does not match the one ID")
                where = f"bus{'es' if len(buses) > 1 else ''} {_bus_names(buses)}"
                out.append(f"{d.path} {what} in {source} ({where}): wrong DBC for this log?")

    # a message whose DLC differs from the DBC's length in most of its frames
    per_message: dict[tuple[str, int], tuple[Any, dict[int, int]]] = {}
    for bus in log_buses:
        lookup = MessageLookup(dbcs.for_bus(bus), j1939=j1939, bus=bus)
        for fid, ext in keys_by_bus[bus]:
            hit = lookup.find(fid, ext or fid > 0x7FF)
            if hit is None:
                continue
            msg = hit[1]
            entry = per_message.setdefault((bus, id(msg)), (msg, {}))
            for ln, n in frames_per_key[(bus, fid, ext)].items():
                entry[1][ln] = entry[1].get(ln, 0) + n
    dlc_lines: list[tuple[tuple[str, int, str], str]] = []
    for (bus, _), (msg, lens) in per_message.items():
        try:
            length = msg.plan().length
        except ValueError:  # the decoder counts its frames as unknown (and warns)
            continue
        total = sum(lens.values())
        off = {ln: n for ln, n in lens.items() if ln != length}
        wrong = sum(off.values())
        if wrong <= DLC_MAJORITY * total:
            continue
        seen = sorted(off, key=lambda ln: (-off[ln], ln))
        dlcs = ", ".join(str(ln) for ln in seen[:3]) + (", ..." if len(seen) > 3 else "")
        line = (f"{msg.name} (0x{msg.frame_id:X}, {_bus_names([bus])}): DLC {dlcs} in {wrong:,} of {total:,} "
                f"frames, DBC says {length}")
        if any(ln < length for ln in off):
            line += "; shorter frames are not decoded"
        dlc_lines.append(((bus, msg.frame_id, msg.name), line))
    out.extend(line for _, line in sorted(dlc_lines))
    return out


def read_inputs(paths: list[Path], *, fmt: str = "auto", period_s: float | None = None, tz: str = "UTC"
                ) -> tuple[pl.DataFrame, list[ParseReport]]:
    """Read every input into one frames table (in input order) and its parse reports."""
    from pipeline.frames.read import read_frames

    tables, reports = [], []
    for p in paths:
        df, rep = read_frames(Path(p), format=fmt, period_s=period_s, tz=tz)
        tables.append(df)
        reports.append(rep)
    frames = pl.concat(tables, how="vertical") if len(tables) > 1 else tables[0]
    return frames, reports


class _InputTables:
    """One input as decoder input, in file order, with read_frames' report for it.

    Candump logs come as lists of GroupedFrames (frames grouped by key in the parsing threads, about
    `chunk_frames` frames per item); other formats as one frames table, sorted by t_ns as read_frames
    sorts it. For grouped frames the decoder restores time order per message, which is the order the
    sorted table gives. `report` is complete once iteration has ended and equals read_frames' report.
    """

    def __init__(self, path: Path, fmt: str, period_s: float | None, tz: str,
                 chunk_frames: int | None) -> None:
        self.path, self.fmt, self.period_s, self.tz, self.chunk_frames = path, fmt, period_s, tz, chunk_frames
        self.report: ParseReport | None = None

    def __iter__(self) -> Iterator[pl.DataFrame | list]:
        from pipeline.frames.read import detect_format, read_frames

        fmt = detect_format(self.path) if self.fmt == "auto" else self.fmt
        if fmt != "candump":
            df, self.report = read_frames(self.path, format=self.fmt, period_s=self.period_s, tz=self.tz)
            yield df
            return
        from pipeline.frames.candump import CandumpLogChunks

        chunks = CandumpLogChunks(self.path, name=str(self.path), chunk_frames=self.chunk_frames,
                                  grouped=True)
        yield from chunks
        report = chunks.report
        if chunks.behind:  # the note read_frames' sort_by_time writes for the whole table
            report.notes.append(
                f"{chunks.behind} frames arrived earlier in time than the frame before them; "
                "table stable-sorted by t_ns"
            )
        if self.fmt == "auto":
            report.notes.insert(0, f"format detected: {fmt}")
        self.report = report


def read_chunks(paths: list[Path], *, fmt: str = "auto", period_s: float | None = None, tz: str = "UTC",
                chunk_frames: int | None = DEFAULT_CHUNK_FRAMES) -> Iterator[pl.DataFrame | list]:
    """The chunks decode_files reads from `paths` (and hands its `on_chunk`), in order: for a second pass."""
    for p in paths:
        yield from _InputTables(Path(p), fmt, period_s, tz, chunk_frames)


def _prefetch(items: Iterable, depth: int = 1) -> Iterator:
    """Iterate `items` in a background thread, up to `depth` items ahead (exceptions re-raised here).

    The thread starts the next item only once the one before it was taken, so at most `depth` + 1 items
    are alive at once: the one being used here and the ones being made or waiting."""
    q: queue.Queue = queue.Queue()
    done = object()
    stop = threading.Event()
    tokens = threading.Semaphore(depth)

    def run() -> None:
        try:
            it = iter(items)
            while True:
                while not tokens.acquire(timeout=0.1):
                    if stop.is_set():
                        return
                if stop.is_set():
                    return
                try:
                    item = next(it)
                except StopIteration:
                    break
                q.put((item, None))
                del item
            q.put((done, None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            q.put((done, exc))

    thread = threading.Thread(target=run, name="n2c-read-ahead", daemon=True)
    thread.start()
    try:
        while True:
            item, exc = q.get()
            if item is done:
                if exc is not None:
                    raise exc
                return
            tokens.release()
            yield item
            del item
    finally:
        stop.set()
        thread.join()


def decode_files(paths: list[Path], dbcs, out_dir: Path, *, fmt: str = "auto", period_s: float | None = None,
                 tz: str = "UTC", j1939: bool = False, source: str | None = None,
                 progress: Callable[[str], None] | None = None,
                 chunk_frames: int | None = DEFAULT_CHUNK_FRAMES,
                 on_chunk: Callable[[Any], None] | None = None) -> DecodeOutcome:
    """Read, decode and write `out_dir/<MESSAGE>.parquet`; `progress(step: str)` is called between steps.

    `chunk_frames` bounds the frames held in memory at once for candump logs (None: whole files).
    `on_chunk(item)` sees every chunk before it is decoded (a list of GroupedFrames for a candump log, else
    a frames table), so that other passes over the frames (the CAN quality section) share this one read;
    it must copy what it keeps.
    """
    from pipeline.dbc.decode import FrameDecoder, summary_dict
    from pipeline.dbc.write import MessageFiles

    tick = progress or (lambda step: None)
    inputs = [_InputTables(Path(p), fmt, period_s, tz, chunk_frames) for p in paths]
    decoder = FrameDecoder(dbcs, j1939=j1939)
    label = source if source is not None else ",".join(str(p) for p in paths)

    def tables() -> Iterator:
        for inp in inputs:
            yield from inp

    counts = FrameCounts()
    tick("read")
    with MessageFiles(out_dir, dbc_sha256=dbcs.sha256, source=label) as files:
        for i, frames in enumerate(_prefetch(tables())):
            tick(f"decode chunk {i + 1}")
            if on_chunk is not None:
                on_chunk(frames)
            if isinstance(frames, list):  # GroupedFrames parts of a candump log
                counts.add_grouped(frames)
                decoder.decode_grouped(frames, sink=files.add)
            else:
                counts.add_frames(frames)
                decoder.decode(frames, sink=files.add)
            del frames
        tick("write")
        written = files.commit(decoder.totals)
    reports = [inp.report for inp in inputs]
    warnings = fit_warnings(counts, decoder.bus_dbcs, source=label, j1939=j1939)
    summary = summary_dict(decoder.totals)
    summary["warnings"] = [*summary["warnings"], *warnings]
    return DecodeOutcome(frames=decoder.totals.frames, summary=summary, reports=reports, written=written,
                         warnings=warnings, totals=decoder.totals)
