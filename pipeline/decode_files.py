"""Decode recordings to per-message Parquet: read every input, decode with the DBCs, write atomically.

This is what `n2c decode` and the DVC `decode` stage run; it returns the decode summary and the
readers' parse reports so the caller (CLI, quality report) can show what was skipped.

Candump logs are read, decoded and written in chunks of `chunk_frames` frames, so memory is bounded by
the chunk, not by the recording: while one chunk is decoded (and its messages written, one Parquet row
group per chunk) the next one is read in a background thread. Other formats are read whole. The files
are the same as from one whole-recording decode: same rows in the same order, same metadata and counts
(frames are stable-sorted by time per input as `read_frames` does; a message whose chunks overlap in time
is re-sorted when its file is finished), and nothing is renamed into place before the last chunk is done.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from pipeline._startup import lazy_import
from pipeline.frames.schema import ParseReport

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

# Peak memory grows with the chunk, not the file: measured on a 20 M-frame KIA log, ~1.0 GB at 5 M frames
# per chunk, ~0.4 GB at 1 M, ~2 GB for the whole file in one piece.
DEFAULT_CHUNK_FRAMES = 5_000_000


@dataclass
class DecodeOutcome:
    """What a decode run did: frames read, the decoder's summary_dict, and one ParseReport per input."""

    frames: int
    summary: dict
    reports: list[ParseReport]
    written: dict[str, Path]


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

    def __init__(self, path: Path, fmt: str, period_s: float | None, tz: str, chunk_frames: int | None) -> None:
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

        chunks = CandumpLogChunks(self.path, name=str(self.path), chunk_frames=self.chunk_frames, grouped=True)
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


def _prefetch(items: Iterator, depth: int = 1) -> Iterator:
    """Iterate `items` in a background thread, up to `depth` items ahead (exceptions re-raised here)."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def run() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        q.put((item, None), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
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
            yield item
    finally:
        stop.set()
        thread.join()


def decode_files(paths: list[Path], dbcs, out_dir: Path, *, fmt: str = "auto", period_s: float | None = None,
                 tz: str = "UTC", j1939: bool = False, source: str | None = None,
                 progress: Callable[[str], None] | None = None,
                 chunk_frames: int | None = DEFAULT_CHUNK_FRAMES) -> DecodeOutcome:
    """Read, decode and write `out_dir/<MESSAGE>.parquet`; `progress(step: str)` is called between steps.

    `chunk_frames` bounds the frames held in memory at once for candump logs (None: whole files).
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

    tick("read")
    with MessageFiles(out_dir, dbc_sha256=dbcs.sha256, source=label) as files:
        for i, frames in enumerate(_prefetch(tables())):
            tick(f"decode chunk {i + 1}")
            if isinstance(frames, list):  # GroupedFrames parts of a candump log
                decoder.decode_grouped(frames, sink=files.add)
            else:
                decoder.decode(frames, sink=files.add)
            del frames
        tick("write")
        written = files.commit(decoder.totals)
    reports = [inp.report for inp in inputs]
    return DecodeOutcome(frames=decoder.totals.frames, summary=summary_dict(decoder.totals), reports=reports,
                         written=written)
