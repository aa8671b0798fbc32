"""DVC stage `quality`: every drive's CAN, timeline and video accounting -> reports/quality/."""

import json
import sys

import polars as pl
from _params import ROOT, params

from pipeline._startup import preload_can_without_mf4
from pipeline.dataset import vehicle_dbcs
from pipeline.dbc import decode_frames
from pipeline.frames.read import read_frames
from pipeline.quality import can_quality, drive_quality, stale_s_from_vehicle, timeline_quality, video_quality
from pipeline.quality import write_quality_report as write_report
from pipeline.timeline import parquet_metadata
from pipeline.vehicles import load_vehicle

preload_can_without_mf4()
drives = []
for dataset, ds in params()["datasets"].items():
    if "vehicle" not in ds or not (ROOT / "data/raw" / dataset).exists():
        continue
    vehicle = load_vehicle(ROOT / ds["vehicle"])
    dbcs = None  # loaded on the first drive that has a CAN log (Udacity exports have none)
    for drive in ds["drives"]:
        raw, tl = ROOT / "data/raw" / dataset / drive, ROOT / "data/timeline" / dataset / f"drive={drive}/part.parquet"
        can = None
        if (raw / "can.log").exists():
            dbcs = dbcs or vehicle_dbcs(vehicle)
            frames, report = read_frames(raw / "can.log")
            can = can_quality(frames, report, dbcs, stale_s_by_message=stale_s_from_vehicle(vehicle),
                              decoded=decode_frames(frames, dbcs))
        timeline = timeline_quality(json.loads(parquet_metadata(tl)["n2c.timeline_report"]), pl.read_parquet(tl))
        vrep = ROOT / "data/frames" / dataset / f"drive={drive}/video_report.json"
        video = video_quality(json.loads(vrep.read_text())) if vrep.exists() else None
        drives.append(drive_quality(dataset, drive, can=can, timeline=timeline, video=video))
        print(f"{dataset}/{drive}: {drives[-1]['totals']}", file=sys.stderr)
write_report(drives, ROOT / "reports/quality")
