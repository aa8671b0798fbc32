"""DVC stage `evaluate@<dataset>`: every metric of the dataset's tables from its predictions (plus the
noise study, the unified framework and the path-tracker pairs, written as prediction files under
data/evaluation/<dataset>/) -> reports/evaluation/<dataset>.json (flat dotted keys)."""

import json
import sys

from _params import ROOT, dataset, params

from pipeline.core.atomic import write_text_atomic
from pipeline.dataset.splits import split_by_drive
from pipeline.evaluate.open_loop import evaluate_dataset

spec, e = dataset(sys.argv[1]), params()["evaluate"]
train_drives, test_drives = split_by_drive(list(spec.drives), test_drives=list(spec.test_drives))
pairs, gains = None, {}
if spec.name in e["pairs"]["datasets"]:  # the path trackers need the GNSS pose of every row
    import polars as pl

    from pipeline.evaluate.open_loop import tracker_pairs

    train = [pl.read_parquet(ROOT / "data/timeline" / spec.name / f"drive={d}" / "part.parquet")
             for d in train_drives]
    pairs, gains = tracker_pairs(train, ROOT / spec.vehicle, tracker_params=e["pairs"]["trackers"])
metrics = evaluate_dataset(
    dataset=spec.name, models_dir=ROOT / "models" / spec.name,
    predictions_root=ROOT / "data/predictions" / spec.name, timeline_root=ROOT / "data/timeline" / spec.name,
    out_root=ROOT / "data/evaluation" / spec.name,
    test_drives=test_drives, sigmas=e["noise_sigmas"], noise_seed=e["noise_seed"],
    unified_controllers=e["unified_controllers"], sim_root=ROOT / spec.raw if spec.simulated else None,
    pairs=pairs) | gains
write_text_atomic(json.dumps(metrics, indent=1) + "\n", ROOT / "reports/evaluation" / f"{spec.name}.json")
print(f"{spec.name}: {len(metrics)} metrics over {len(test_drives)} test drive(s)", file=sys.stderr)
