"""DVC stage `timeline@<dataset>-<drive>`: decoded messages + camera times + GNSS -> the drive's timeline.

Written to data/timeline/<dataset>/drive=<drive>/."""

import sys

from _params import ROOT, drive, params

from pipeline.timeline.drive import timeline_drive
from pipeline.vehicle.signal_map import load_vehicle

dataset, name = sys.argv[1], sys.argv[2]
spec, t = drive(dataset, name), params()["timeline"]
rep = timeline_drive(ROOT / "data/decoded" / dataset / f"drive={name}", ROOT / spec.drive_dir(name),
                     load_vehicle(ROOT / spec.vehicle), ROOT / "data/timeline" / dataset / f"drive={name}",
                     drive=name, rate_hz=t["rate_hz"], frame_tol_s=t["frame_tol_s"],
                     pose_stale_s=t["pose_stale_s"])
print(f"{dataset}/{name}: {rep['rows']:,} rows in {rep['segments']} segment(s)", file=sys.stderr)
