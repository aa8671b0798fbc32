"""DVC stage `closed_loop_gains@<dataset>` (simulated datasets): the PID gains of both trackers searched in
closed loop on the training drives' routes -> data/pid_gains/<dataset>.json, which closed_loop@ drives
with. Its own stage: a retrained net never searches the gains again (they depend on routes and car only)."""

import sys

from _params import ROOT, dataset, params

from pipeline.core.atomic import write_text_atomic
from pipeline.dataset.splits import split_by_drive
from pipeline.evaluate.closed_loop import tune_dataset_gains
from pipeline.evaluate.closed_loop_tune import gains_to_json

spec, p = dataset(sys.argv[1]), params()
if not spec.simulated:
    raise ValueError(f"closed_loop.datasets lists {spec.name}, which is not simulated: the gains are "
                     "searched on a simulated drive's route")
train_drives, _ = split_by_drive(list(spec.drives), test_drives=list(spec.test_drives))
tuned = tune_dataset_gains(ROOT / spec.raw, vehicle_map=ROOT / spec.vehicle, train_drives=train_drives,
                           settings=p["closed_loop"], tracker_params=p["evaluate"]["pairs"]["trackers"],
                           workers=p["engine"].get("workers"))  # undeclared: when, not what
write_text_atomic(gains_to_json(tuned), ROOT / "data/pid_gains" / f"{spec.name}.json")
for trk, g in tuned.items():
    print(f"{spec.name}/{trk}: cost {g.cost:.4g} after {g.n_evaluated} candidates on {len(train_drives)} "
          f"training route(s), {g.wall_s:.1f} s", file=sys.stderr)
