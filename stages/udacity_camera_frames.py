"""DVC stage `udacity_camera_frames@<dataset>-<drive>`: center/*.jpg of a Udacity export -> frame shards.

Written to data/frames/<dataset>/drive=<drive>/."""

import sys

from _params import ROOT, drive, params

from pipeline.dataset import write_json
from pipeline.udacity import udacity_frames

dataset, name = sys.argv[1], sys.argv[2]
f = params()["camera_frames"]
out = ROOT / "data/frames" / dataset / f"drive={name}"
index, report = udacity_frames(ROOT / drive(dataset, name).drive_dir(name), out,
                               size=(f["width"], f["height"]), shard_frames=f["shard_frames"])
write_json(report, out / "video_report.json")
print(f"{dataset}/{name}: {report['frames_decoded']}/{report['frames_expected']} frames", file=sys.stderr)
