"""One drive through the `decode` stage: its CAN log decoded by the vehicle's DBCs to per-message Parquet,
with a decode report the data-quality stage collects. `on_chunk` lets a caller see every chunk of frames the
decoder reads (the CAN quality section, pipeline.quality.can_drive, is computed from the same read)."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pipeline.core.atomic import write_json
from pipeline.ingest.decode_files import DEFAULT_CHUNK_FRAMES, DecodeOutcome
from pipeline.vehicle.dbcs import vehicle_dbcs
from pipeline.vehicle.signal_map import Vehicle

DECODE_REPORT = "decode_report.json"


def decode_drive_outcome(raw_dir: Path, vehicle: Vehicle, out_dir: Path, *, log_name: str = "can.log",
                         chunk_frames: int | None = DEFAULT_CHUNK_FRAMES, dbcs: Any = None,
                         on_chunk: Callable[..., None] | None = None) -> tuple[dict, DecodeOutcome]:
    """Decode `raw_dir/<log_name>` by the vehicle's DBCs (or `dbcs`, loaded by the caller) to
    `out_dir/<MESSAGE>.parquet` + decode_report.json; the report and the decoder's outcome (parse reports,
    running totals). `chunk_frames`: frames per chunk of a candump log (None: the whole file);
    `on_chunk` is called with each chunk the decoder reads (pipeline.ingest.decode_files)."""
    from pipeline.ingest.decode_files import decode_files

    log = Path(raw_dir) / log_name
    if not log.exists():
        raise FileNotFoundError(f"{log}: no CAN log in this drive (expected {log_name})")
    out_dir = Path(out_dir)
    if out_dir.exists():
        shutil.rmtree(out_dir)  # a message that vanished from the DBC must not survive from an old run
    out_dir.mkdir(parents=True)
    dbcs = vehicle_dbcs(vehicle) if dbcs is None else dbcs
    outcome = decode_files([log], dbcs, out_dir, source=str(log), chunk_frames=chunk_frames,
                           on_chunk=on_chunk)
    report = {
        "log": str(log),
        "vehicle": vehicle.name,
        "dbc_sha256": dbcs.sha256,
        "dbc_warnings": list(dbcs.warnings),
        "frames_read": outcome.frames,
        "parse": [r.to_dict() for r in outcome.reports],
        "decode": outcome.summary,
    }
    write_json(report, out_dir / DECODE_REPORT)
    return report, outcome


def decode_drive(raw_dir: Path, vehicle: Vehicle, out_dir: Path, *, log_name: str = "can.log",
                 chunk_frames: int | None = DEFAULT_CHUNK_FRAMES) -> dict:
    """Decode `raw_dir/can.log` by the vehicle's DBCs to `out_dir/<MESSAGE>.parquet` + decode_report.json
    (no quality section: `pipeline.quality.can_drive.decode_drive_with_quality` is what the stage runs)."""
    return decode_drive_outcome(raw_dir, vehicle, out_dir, log_name=log_name, chunk_frames=chunk_frames)[0]
