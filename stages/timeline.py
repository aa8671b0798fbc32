"""DVC stage `timeline@<drive>`: decoded messages + camera times + GNSS -> data/timeline/<dataset>/drive=<drive>/."""

import sys

from _params import ROOT, params

from pipeline.dataset import timeline_drive
from pipeline.vehicles import load_vehicle

dataset, drive = sys.argv[1], sys.argv[2]
p = params()
vehicle = load_vehicle(ROOT / p["datasets"][dataset]["vehicle"])
rep = timeline_drive(ROOT / "data/decoded" / dataset / f"drive={drive}", ROOT / "data/raw" / dataset / drive, vehicle,
                     ROOT / "data/timeline" / dataset / f"drive={drive}", drive=drive,
                     rate_hz=p["timeline"]["rate_hz"], frame_tol_s=p["timeline"]["frame_tol_s"],
                     pose_stale_s=p["timeline"]["pose_stale_s"])
print(f"{dataset}/{drive}: {rep['rows']:,} rows in {rep['segments']} segment(s)", file=sys.stderr)
