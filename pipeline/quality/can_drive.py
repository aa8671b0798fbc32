"""The CAN section of one drive's quality report, written beside its decoded messages by the `decode` stage
so that the quality stage reads decoded outputs only, never the raw drives.

`decode_drive_with_quality` makes it from the decode's own read of the log: a ChunkedStreams
(pipeline.quality.can_stream) is handed every chunk the decoder gets and folds it into running statistics
per (bus, id) stream, so memory is bounded by the chunk, not by the log; `can_quality_streams` reads the
section off them once the decode is done. `can_quality_drive` is the earlier two-pass way (read the whole
log again, decode it again, statistics over the whole frames table); both give the same JSON.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.core.atomic import write_json
from pipeline.core.startup import lazy_import
from pipeline.vehicle.dbcs import vehicle_dbcs
from pipeline.vehicle.signal_map import Vehicle

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

CAN_QUALITY = "can_quality.json"  # the CAN section of the data-quality report, made where the log is read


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


def decode_drive_with_quality(raw_dir: Path, vehicle: Vehicle, out_dir: Path, *, log_name: str = "can.log",
                              chunk_frames: int | None = None) -> dict:
    """What `decode@` runs: the drive decoded (pipeline.ingest.drive) and its CAN quality section written to
    out_dir/can_quality.json from the frames of that same read (ChunkedStreams), so the log is read once
    (twice only for a stream whose chunks go back in time: pipeline.quality.can_stream); the same JSON as
    `can_quality_drive`, which reads it a second time. Returns the decode report."""
    from pipeline.ingest.decode_files import DEFAULT_CHUNK_FRAMES, read_chunks
    from pipeline.ingest.drive import decode_drive_outcome
    from pipeline.quality.can import can_quality_streams, stale_s_from_vehicle
    from pipeline.quality.can_stream import ChunkedStreams

    chunk = DEFAULT_CHUNK_FRAMES if chunk_frames is None else chunk_frames
    dbcs = vehicle_dbcs(vehicle)
    stale = stale_s_from_vehicle(vehicle)
    log = Path(raw_dir) / log_name
    streams = ChunkedStreams(dbcs, stale_s_by_message=stale,
                             reread=lambda: read_chunks([log], chunk_frames=chunk))
    report, outcome = decode_drive_outcome(raw_dir, vehicle, out_dir, log_name=log_name, dbcs=dbcs,
                                           on_chunk=streams.add, chunk_frames=chunk)
    can = can_quality_streams(streams, outcome.reports, dbcs, decoded=outcome.totals,
                              stale_s_by_message=stale)
    write_json(can, Path(out_dir) / CAN_QUALITY)
    return report
