"""DVC stage `quality`: every drive's CAN, timeline and video accounting -> reports/quality/.

It reads stage outputs only (the CAN section is made by decode@, where the log is read), and replaces
reports/quality/ as a whole only once the new report is complete: a failure leaves the old one."""

import json
import sys

from _params import ROOT, params

from pipeline.core.atomic import replace_dir_atomic
from pipeline.core.startup import lazy_import
from pipeline.project.dataset_config import dataset_specs
from pipeline.quality import drive_quality, timeline_quality, video_quality
from pipeline.quality import write_quality_report as write_report
from pipeline.quality.can_drive import CAN_QUALITY
from pipeline.timeline.resample import parquet_metadata

pl = lazy_import("polars")  # on first use: after the params are read

drives = []
for spec in dataset_specs(params()).values():
    for name in spec.drives:
        tl = ROOT / "data/timeline" / spec.name / f"drive={name}/part.parquet"
        can_json = ROOT / "data/decoded" / spec.name / f"drive={name}" / CAN_QUALITY
        can = json.loads(can_json.read_text()) if spec.kind == "can" else None
        timeline = timeline_quality(json.loads(parquet_metadata(tl)["n2c.timeline_report"]),
                                    pl.read_parquet(tl))
        vrep = ROOT / "data/frames" / spec.name / f"drive={name}/video_report.json"
        vdoc = json.loads(vrep.read_text()) if vrep.exists() else {"camera": False}
        video = video_quality(vdoc) if vdoc.get("camera", True) else None
        drives.append(drive_quality(spec.name, name, can=can, timeline=timeline, video=video))
        t = drives[-1]["totals"]
        line = (f"{spec.name}/{name}: coverage {t['timeline_coverage']:.2%}, "
                f"{t['timeline_segments']} segment(s)")
        if can:
            line += (f", CAN {t['can_frames']:,} frames, {t['can_frames_lost']:,} lost, "
                     f"{t['can_unparsable_lines']:,} bad lines, {t['can_unknown_ids']} unknown IDs")
        if video:
            line += f", video {t['video_frames_decoded']:,} frames, {t['video_dropped']:,} dropped"
        print(line, file=sys.stderr)
replace_dir_atomic(ROOT / "reports/quality", lambda tmp: write_report(drives, tmp))
