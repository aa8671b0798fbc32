"""DVC stage `windows@<dataset>`: the dataset's drives' timelines -> {train,test}.parquet + norm.json.

Written to data/windows/<dataset>/."""

import sys

from _params import ROOT, dataset, params

from pipeline.dataset.build import windows_dataset

spec = dataset(sys.argv[1])
p = params()
w = p["windows"]
rep = windows_dataset(ROOT / "data/timeline" / spec.name, ROOT / "data/windows" / spec.name,
                      length=w["length"],
                      stride=w["stride"], inputs=w["inputs"], targets=w["targets"], drives=spec.drives,
                      test_drives=spec.test_drives, meta={"rate_hz": p["timeline"]["rate_hz"]})
print(f"{spec.name}: {rep['train_windows']:,} train windows ({', '.join(rep['train_drives'])}), "
      f"{rep['test_windows']:,} test windows ({', '.join(rep['test_drives'])})", file=sys.stderr)
