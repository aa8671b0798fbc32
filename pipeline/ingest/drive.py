"""One drive through the `decode` stage: its CAN log decoded by the vehicle's DBCs to per-message Parquet,
with a decode report the data-quality stage collects."""

from __future__ import annotations

import shutil
from pathlib import Path

from pipeline.core.atomic import write_json
from pipeline.vehicle.dbcs import vehicle_dbcs
from pipeline.vehicle.signal_map import Vehicle

DECODE_REPORT = "decode_report.json"


def decode_drive(raw_dir: Path, vehicle: Vehicle, out_dir: Path, *, log_name: str = "can.log") -> dict:
    """Decode `raw_dir/can.log` by the vehicle's DBCs to `out_dir/<MESSAGE>.parquet` + decode_report.json."""
    from pipeline.ingest.decode_files import decode_files

    log = Path(raw_dir) / log_name
    if not log.exists():
        raise FileNotFoundError(f"{log}: no CAN log in this drive (expected {log_name})")
    out_dir = Path(out_dir)
    if out_dir.exists():
        shutil.rmtree(out_dir)  # a message that vanished from the DBC must not survive from an old run
    out_dir.mkdir(parents=True)
    dbcs = vehicle_dbcs(vehicle)
    outcome = decode_files([log], dbcs, out_dir, source=str(log))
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
    return report
