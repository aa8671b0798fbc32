"""DVC stage `udacity_timeline@<drive>`: a Udacity export (steering.csv, ...) -> data/timeline/udacity/drive=<drive>/."""

import sys

from _params import ROOT, params

from pipeline.dataset import write_json
from pipeline.timeline import write_timeline
from pipeline.udacity import udacity_timeline
from pipeline.vehicles import load_vehicle

drive = sys.argv[1]
p = params()
vehicle = load_vehicle(ROOT / p["datasets"]["udacity"]["vehicle"])
t = p["timeline"]
df, rep = udacity_timeline(ROOT / "data/raw/udacity" / drive, vehicle, rate_hz=t["rate_hz"],
                           frame_tol_ns=int(round(t["frame_tol_s"] * 1e9)), pose_stale_s=t["udacity_pose_stale_s"])
out = ROOT / "data/timeline/udacity" / f"drive={drive}"
write_timeline(df, out / "part.parquet", report=rep, vehicle=vehicle, metadata={"n2c.drive": drive})
write_json({"drive": drive, "rows": df.height, **rep.to_dict()}, out / "timeline_report.json")
print(f"udacity/{drive}: {df.height:,} rows in {rep.to_dict()['segments']} segment(s)", file=sys.stderr)
