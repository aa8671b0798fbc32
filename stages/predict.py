"""DVC stage `predict@<dataset>`: every model of models/<dataset>/ (and its baselines/) on the test
drives' timelines -> data/predictions/<dataset>/<model>/drive=<d>/part.parquet."""

import sys

from _params import ROOT, dataset, params

from pipeline.dataset.splits import split_by_drive
from pipeline.evaluate.predict import predict_dataset

spec = dataset(sys.argv[1])
_, test_drives = split_by_drive(list(spec.drives), test_drives=list(spec.test_drives))
rows = predict_dataset(ROOT / "models" / spec.name, ROOT / "data/timeline" / spec.name,
                       ROOT / "data/frames" / spec.name, ROOT / "data/predictions" / spec.name,
                       test_drives=test_drives, threads=params()["train"].get("threads"))
print(f"{spec.name}: {len({r['model'] for r in rows})} models x {len(test_drives)} test drive(s), "
      f"{sum(r['rows'] for r in rows):,} predicted rows", file=sys.stderr)
