"""DVC stage `windows@<dataset>`: every drive's timeline -> data/windows/<dataset>/{train,test}.parquet + norm.json."""

import sys

from _params import ROOT, params

from pipeline.dataset import windows_dataset

dataset = sys.argv[1]
p = params()
w = p["windows"]
rep = windows_dataset(ROOT / "data/timeline" / dataset, ROOT / "data/windows" / dataset, length=w["length"],
                      stride=w["stride"], inputs=w["inputs"], targets=w["targets"],
                      test_drives=p["datasets"][dataset]["test_drives"], meta={"rate_hz": p["timeline"]["rate_hz"]})
print(f"{dataset}: {rep['train_windows']:,} train windows ({', '.join(rep['train_drives'])}), "
      f"{rep['test_windows']:,} test windows ({', '.join(rep['test_drives'])})", file=sys.stderr)
