"""DVC stage `train_image@<dataset>-<net>`: an image net (vision, pilotnet) on the training drives'
camera frames -> models/<dataset>/<net>.pt (speed and steering angle), its curves in reports/train/, its
predictions on the validation blocks in data/validation/<dataset>/<net>.parquet (the report's table)."""

import sys

from _params import ROOT, dataset, declared

from pipeline.dataset.splits import split_by_drive
from pipeline.learn.jobs import train_image

spec, net = dataset(sys.argv[1]), sys.argv[2]
train_drives, _ = split_by_drive(list(spec.drives), test_drives=list(spec.test_drives))
r = train_image(ROOT / "data/timeline" / spec.name, ROOT / "data/frames" / spec.name,
                ROOT / "models" / spec.name / f"{net}.pt", dataset=spec.name, net=net,
                train_drives=train_drives,
                params=declared("train_image", dataset=spec.name, net=net)["train"],
                live_dir=ROOT / "reports/train" / spec.name / net,
                checkpoint=ROOT / "data/checkpoints" / spec.name / f"{net}.ckpt",
                timing_log=ROOT / "data/logs/train" / spec.name / f"{net}.json",
                validation_out=ROOT / "data/validation" / spec.name / f"{net}.parquet")
print(f"{spec.name}/{net}: best validation loss {r.best_val_loss:.5g} at epoch {r.best_epoch} of "
      f"{r.epochs_run}, {r.train_time_s:.1f} s", file=sys.stderr)
