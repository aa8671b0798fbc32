"""DVC stage `camera_frames@<dataset>-<drive>`: front.mp4 -> resized uint8 frame shards.

Written to data/frames/<dataset>/drive=<drive>/. A drive without a camera (no front.mp4) gets a
video_report.json that says so, and no shards."""

import sys

from _params import ROOT, drive, params

from pipeline.core.atomic import write_json
from pipeline.video.codec import extract_frames

dataset, name = sys.argv[1], sys.argv[2]
f = params()["camera_frames"]
raw, out = ROOT / drive(dataset, name).drive_dir(name), ROOT / "data/frames" / dataset / f"drive={name}"
if not (raw / "front.mp4").exists():
    write_json({"camera": False, "note": f"no front.mp4 in {raw}/: this drive has no camera"},
               out / "video_report.json")
    print(f"{dataset}/{name}: no camera (no front.mp4)", file=sys.stderr)
    sys.exit(0)
csv = raw / "front.frames.csv"
index, report = extract_frames(raw / "front.mp4", csv if csv.exists() else None, out,
                               size=(f["width"], f["height"]), shard_frames=f["shard_frames"])
write_json(report.to_dict(), out / "video_report.json")
print(f"{dataset}/{name}: {report.summary()}", file=sys.stderr)
