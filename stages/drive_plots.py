"""DVC stage `drive_plots`: per drive, a plot of speed/steering/pedals/torque and one camera frame (reports/drives/)."""

import sys

import polars as pl
import yaml
from _params import ROOT, params

from pipeline.plots import plot_drive, save_frame_png
from pipeline.video import read_video

for dataset, ds in params()["datasets"].items():
    if not ds.get("plots", True):
        continue
    for drive in ds["drives"]:
        tl = pl.read_parquet(ROOT / "data/timeline" / dataset / f"drive={drive}/part.parquet")
        meta_path = ROOT / "data/raw" / dataset / drive / "meta.yaml"
        meta = yaml.safe_load(meta_path.read_text()) if meta_path.exists() else {}
        out = ROOT / "reports/drives" / dataset
        plot_drive(tl, out / f"{drive}.png", title=f"{dataset}/{drive}",
                   noise_floor=meta.get("noise_floor_rms_normalised"))
        video = ROOT / "data/raw" / dataset / drive / "front.mp4"
        if video.exists():
            stream = read_video(video)
            for i, frame in stream:
                if i == 200:
                    save_frame_png(frame, out / f"{drive}_frame.png", scale=3)
                    break
        print(f"{dataset}/{drive}: plots -> {out}", file=sys.stderr)
