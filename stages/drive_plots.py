"""DVC stage `drive_plots@<dataset>`: per drive, a plot of speed/steering/pedals/torque and one camera frame
(reports/drives/<dataset>/), swapped in as a whole once complete: a failure leaves the old plots."""

import sys

import yaml
from _params import ROOT, dataset

from pipeline.core.atomic import replace_dir_atomic
from pipeline.core.startup import lazy_import
from pipeline.report.drive_plots import plot_drive, save_frame_png
from pipeline.video.codec import read_video

pl = lazy_import("polars")  # on first use: after the params are read

spec = dataset(sys.argv[1])


def plots(out):
    for drive in spec.drives if spec.plots else ():
        raw = ROOT / spec.drive_dir(drive)
        tl = pl.read_parquet(ROOT / "data/timeline" / spec.name / f"drive={drive}/part.parquet")
        meta = yaml.safe_load((raw / "meta.yaml").read_text()) if (raw / "meta.yaml").exists() else {}
        plot_drive(tl, out / f"{drive}.png", title=f"{spec.name}/{drive}",
                   noise_floor=meta.get("noise_floor_rms_normalised"))
        if (raw / "front.mp4").exists():
            for i, frame in read_video(raw / "front.mp4"):
                if i == 200:
                    save_frame_png(frame, out / f"{drive}_frame.png", scale=3)
                    break
        print(f"{spec.name}/{drive}: plots -> reports/drives/{spec.name}/", file=sys.stderr)


replace_dir_atomic(ROOT / "reports/drives" / spec.name, plots)
