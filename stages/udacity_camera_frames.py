"""DVC stage `udacity_camera_frames@<dataset>-<drive>`: center/*.jpg of a Udacity export -> frame shards.

The drive folder may hold the ROS bags instead (*.bag; params `udacity_bags`, optional).
Written to data/frames/<dataset>/drive=<drive>/."""

import sys

from _params import ROOT, drive, params

from pipeline.core.atomic import write_json
from pipeline.udacity.rosbag_read import BagOptions, drive_frames

dataset, name = sys.argv[1], sys.argv[2]
f = params()["camera_frames"]
out = ROOT / "data/frames" / dataset / f"drive={name}"
index, report = drive_frames(ROOT / drive(dataset, name).drive_dir(name), out,
                             size=(f["width"], f["height"]), shard_frames=f["shard_frames"],
                             options=BagOptions.from_params(params().get("udacity_bags")))
write_json(report, out / "video_report.json")
print(f"{dataset}/{name}: {report['frames_decoded']}/{report['frames_expected']} frames", file=sys.stderr)
