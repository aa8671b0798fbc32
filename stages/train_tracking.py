"""DVC stage `train_tracking@<dataset>` (closed-loop datasets): the tracking N2C, a net trained by
hindsight relabelling on the training drives' timelines (measured speed / steering history + the
recorded future as the desired one -> throttle, brake, torque) -> models/<dataset>/tracking.pt, its
dvclive curves in reports/train/<dataset>/tracking/. closed_loop@ drives it as PP+TN and MPC+TN."""

import sys

from _params import ROOT, dataset, declared

from pipeline.dataset.splits import split_by_drive
from pipeline.learn.tracking import train_tracking

spec = dataset(sys.argv[1])
p = declared("train_tracking", key=spec.name)
train_drives, _ = split_by_drive(list(spec.drives), test_drives=list(spec.test_drives))
r = train_tracking(ROOT / "data/timeline" / spec.name, ROOT / "models" / spec.name / "tracking.pt",
                   dataset=spec.name, train_drives=train_drives, params=p["train"],
                   rate_hz=float(p["timeline"]["rate_hz"]),
                   checkpoint=ROOT / "data/checkpoints" / spec.name / "tracking.ckpt",
                   live_dir=ROOT / "reports/train" / spec.name / "tracking",
                   timing_log=ROOT / "data/logs/train" / spec.name / "tracking.json")
print(f"{spec.name}/tracking: best validation loss {r.best_val_loss:.5g} at epoch {r.best_epoch} of "
      f"{r.epochs_run}, {r.train_time_s:.1f} s", file=sys.stderr)
