"""Decode recordings to per-message Parquet: read every input, decode with the DBCs, write atomically.

This is what `n2c decode` and the DVC `decode` stage run; it returns the decode summary and the
readers' parse reports so the caller (CLI, quality report) can show what was skipped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import polars as pl

from pipeline.frames.schema import ParseReport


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


def decode_files(paths: list[Path], dbcs, out_dir: Path, *, fmt: str = "auto", period_s: float | None = None,
                 tz: str = "UTC", j1939: bool = False, source: str | None = None, progress=None
                 ) -> DecodeOutcome:
    """Read, decode and write `out_dir/<MESSAGE>.parquet`; `progress(step: str)` is called between steps."""
    from pipeline.dbc import decode_frames, summary_dict, write_messages

    tick = progress or (lambda step: None)
    tick("read")
    frames, reports = read_inputs(paths, fmt=fmt, period_s=period_s, tz=tz)
    tick("decode")
    result = decode_frames(frames, dbcs, j1939=j1939)
    tick("write")
    written = write_messages(result, out_dir, dbc_sha256=dbcs.sha256,
                             source=source if source is not None else ",".join(str(p) for p in paths))
    return DecodeOutcome(frames=len(frames), summary=summary_dict(result), reports=reports, written=written)
