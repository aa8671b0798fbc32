"""The CAN section of one drive's quality report, written beside its decoded messages by the `decode` stage
so that the quality stage reads decoded outputs only, never the raw drives."""

from __future__ import annotations

from pathlib import Path

from pipeline.core.atomic import write_json
from pipeline.vehicle.dbcs import vehicle_dbcs
from pipeline.vehicle.signal_map import Vehicle

CAN_QUALITY = "can_quality.json"  # the CAN section of the data-quality report, made where the log is read


def can_quality_drive(raw_dir: Path, vehicle: Vehicle, out_dir: Path, *, log_name: str = "can.log") -> dict:
    """The CAN section of a drive's quality report (rates, gaps, counters, checksums against the DBC) ->
    out_dir/can_quality.json, so the quality stage reads decoded outputs only, never the raw drives."""
    from pipeline.dbc import decode_frames
    from pipeline.frames.read import read_frames
    from pipeline.quality import can_quality, stale_s_from_vehicle

    dbcs = vehicle_dbcs(vehicle)
    frames, report = read_frames(Path(raw_dir) / log_name)
    can = can_quality(frames, report, dbcs, stale_s_by_message=stale_s_from_vehicle(vehicle),
                      decoded=decode_frames(frames, dbcs))
    write_json(can, Path(out_dir) / CAN_QUALITY)
    return can
