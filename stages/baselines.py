"""DVC stage `baselines@<dataset>`: the zero and mean predictors and the ridge regressions as model files
beside the nets (models/<dataset>/baselines/{zero,mean,ridge_raw,ridge_physics}.pt for the controllers,
image_zero / image_mean for the image models when the dataset trains them), so every table can show
them."""

import sys

from _params import ROOT, dataset, params

from pipeline.dataset.splits import split_by_drive
from pipeline.learn.jobs import make_baselines

spec = dataset(sys.argv[1])
train_drives, _ = split_by_drive(list(spec.drives), test_drives=list(spec.test_drives))
image = ({"timeline_root": ROOT / "data/timeline" / spec.name,
          "frames_root": ROOT / "data/frames" / spec.name, "train_drives": train_drives,
          "targets": params()["train"]["vision"]["targets"]} if spec.vision else None)
written = make_baselines(ROOT / "data/windows" / spec.name, ROOT / "models" / spec.name / "baselines",
                         dataset=spec.name, image=image,
                         validation=params()["train"]["controller"]["validation"])
print(f"{spec.name}: {', '.join(p.stem for p in written)}", file=sys.stderr)
