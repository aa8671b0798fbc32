"""DVC stage `udacity_timeline@<dataset>-<drive>`: a Udacity export (steering.csv, ...) -> its timeline.

The drive folder may hold the ROS bags instead (*.bag; topics and stamp: params `udacity_bags`, optional).
Written to data/timeline/<dataset>/drive=<drive>/."""

import sys

from _params import ROOT, drive, params

from pipeline.core.atomic import write_json
from pipeline.timeline.resample import write_timeline
from pipeline.udacity.rosbag_read import BagOptions, drive_timeline
from pipeline.vehicle.signal_map import load_vehicle

dataset, name = sys.argv[1], sys.argv[2]
spec, t = drive(dataset, name), params()["timeline"]
vehicle = load_vehicle(ROOT / spec.vehicle)
df, rep = drive_timeline(ROOT / spec.drive_dir(name), vehicle, rate_hz=t["rate_hz"],
                         frame_tol_ns=int(round(t["frame_tol_s"] * 1e9)),
                         pose_stale_s=t["udacity_pose_stale_s"],
                         options=BagOptions.from_params(params().get("udacity_bags")))
out = ROOT / "data/timeline" / dataset / f"drive={name}"
write_timeline(df, out / "part.parquet", report=rep, vehicle=vehicle, metadata={"n2c.drive": name})
write_json({"drive": name, "rows": df.height, **rep.to_dict()}, out / "timeline_report.json")
print(f"{dataset}/{name}: {df.height:,} rows in {rep.to_dict()['segments']} segment(s)", file=sys.stderr)
