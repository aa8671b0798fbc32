"""DVC stage `report`: every dataset's evaluation metrics -> reports/metrics/<table>.json (the paper's
tables; DVC metrics), reports/plots/ (figures, and CSVs for `dvc plots`) and reports/README.md."""

import sys

from _params import ROOT, params

from pipeline.project.dataset_config import dataset_specs
from pipeline.report.build import build_reports

p = params()
cells = build_reports(ROOT / "reports/evaluation", ROOT / "data/predictions", ROOT / "reports",
                      datasets=list(dataset_specs(p)), series=p["report"]["series"], profile=p["profile"],
                      closed_loop_root=ROOT / "data/closed_loop", train_root=ROOT / "reports/train",
                      validation_root=ROOT / "data/validation")
print(", ".join(f"{t}: {n} cells" for t, n in cells.items()) + " -> reports/metrics/, reports/README.md",
      file=sys.stderr)
