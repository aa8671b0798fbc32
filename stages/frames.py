"""DVC stage `frames@<drive>`: front.mp4 -> resized uint8 frame shards data/frames/<dataset>/drive=<drive>/."""

import sys

from _params import ROOT, params

from pipeline.dataset import write_json
from pipeline.video import extract_frames

dataset, drive = sys.argv[1], sys.argv[2]
f = params()["frames"]
raw, out = ROOT / "data/raw" / dataset / drive, ROOT / "data/frames" / dataset / f"drive={drive}"
index, report = extract_frames(raw / "front.mp4", raw / "front.frames.csv", out, size=(f["width"], f["height"]),
                               shard_frames=f["shard_frames"])
write_json(report.to_dict(), out / "video_report.json")
print(f"{dataset}/{drive}: {report.summary()}", file=sys.stderr)
