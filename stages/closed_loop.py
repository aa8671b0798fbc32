"""DVC stage `closed_loop@<dataset>` (simulated datasets): every controller pair drives each test drive's
route in the simulator, the PIDs with the gains closed_loop_gains@ tuned on the training routes; the
simulated human on the same route is the reference -> reports/evaluation/closed_loop_<dataset>.json and
data/closed_loop/<dataset>/<drive>/ (runs, paths.png, route.png)."""

import json
import sys

from _params import ROOT, dataset, params

from pipeline.core.atomic import write_text_atomic
from pipeline.dataset.splits import split_by_drive
from pipeline.evaluate.closed_loop import closed_loop_dataset
from pipeline.evaluate.closed_loop_tune import gains_from_json

spec, p = dataset(sys.argv[1]), params()
if not spec.simulated:
    raise ValueError(f"closed_loop.datasets lists {spec.name}, which is not simulated: the closed loop "
                     "drives the simulator on a simulated drive's route (its truth.parquet is the reference)")
_, test_drives = split_by_drive(list(spec.drives), test_drives=list(spec.test_drives))
gains_file = ROOT / "data/pid_gains" / f"{spec.name}.json"  # closed_loop_gains@'s search
metrics = closed_loop_dataset(ROOT / spec.raw, ROOT / "models" / spec.name,
                              ROOT / "data/closed_loop" / spec.name, vehicle_map=ROOT / spec.vehicle,
                              test_drives=test_drives, settings=p["closed_loop"],
                              tracker_params=p["evaluate"]["pairs"]["trackers"],
                              progress=lambda key, res: print(f"{key}: {res.fail_reason or 'completed'} "
                                                              f"({res.wall_time_s:.1f} s)", file=sys.stderr),
                              workers=p["engine"].get("workers"),  # undeclared: when, not what
                              gains=gains_from_json(gains_file.read_text(encoding="utf-8"), str(gains_file)))
write_text_atomic(json.dumps(metrics, indent=1) + "\n",
                  ROOT / "reports/evaluation" / f"closed_loop_{spec.name}.json")
done = sum(v for k, v in metrics.items() if k.endswith(".completed") and not k.startswith("gains."))
runs = sum(1 for k in metrics if k.endswith(".completed") and not k.startswith("gains."))
print(f"{spec.name}: {int(done)} of {runs} closed-loop runs completed the route", file=sys.stderr)
