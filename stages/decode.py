"""DVC stage `decode@<drive>`: data/raw/<dataset>/<drive>/can.log -> data/decoded/<dataset>/drive=<drive>/."""

import sys

from _params import ROOT, params

from pipeline._startup import hide_mf4_until_needed
from pipeline.dataset import decode_drive
from pipeline.vehicles import load_vehicle

hide_mf4_until_needed()
dataset, drive = sys.argv[1], sys.argv[2]
vehicle = load_vehicle(ROOT / params()["datasets"][dataset]["vehicle"])
rep = decode_drive(ROOT / "data/raw" / dataset / drive, vehicle, ROOT / "data/decoded" / dataset / f"drive={drive}")
print(f"{dataset}/{drive}: {rep['frames_read']:,} frames, {rep['decode']['decoded']:,} decoded, "
      f"{sum(p['bad'] for p in rep['parse'])} bad lines", file=sys.stderr)
