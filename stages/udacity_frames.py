"""DVC stage `udacity_frames@<drive>`: center/*.jpg of a Udacity export -> frame shards data/frames/udacity/drive=<drive>/."""

import sys

from _params import ROOT, params

from pipeline.dataset import write_json
from pipeline.udacity import udacity_frames

drive = sys.argv[1]
f = params()["frames"]
out = ROOT / "data/frames/udacity" / f"drive={drive}"
index, report = udacity_frames(ROOT / "data/raw/udacity" / drive, out, size=(f["width"], f["height"]),
                               shard_frames=f["shard_frames"])
write_json(report, out / "video_report.json")
print(f"udacity/{drive}: {report['frames_decoded']}/{report['frames_expected']} frames", file=sys.stderr)
