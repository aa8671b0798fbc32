"""DVC stage `decode@<dataset>-<drive>`: a drive's CAN log -> data/decoded/<dataset>/drive=<drive>/
(one Parquet per message, decode_report.json, and can_quality.json for the quality stage), from one read
of the log: the CAN quality section is computed from the frames the decode reads."""

import sys

from _params import ROOT, drive

from pipeline.quality.can_drive import decode_drive_with_quality
from pipeline.vehicle.signal_map import load_vehicle

dataset, name = sys.argv[1], sys.argv[2]
spec = drive(dataset, name)
raw, out, vehicle = (ROOT / spec.drive_dir(name), ROOT / "data/decoded" / dataset / f"drive={name}",
                     load_vehicle(ROOT / spec.vehicle))
rep = decode_drive_with_quality(raw, vehicle, out, log_name=spec.log_name)
for w in dict.fromkeys(rep["dbc_warnings"] + rep["decode"].get("warnings", [])):  # each once, in order
    print(f"warning: {dataset}/{name}: {w}", file=sys.stderr)
print(f"{dataset}/{name}: {rep['frames_read']:,} frames, {rep['decode']['decoded']:,} decoded, "
      f"{sum(p['bad'] for p in rep['parse'])} bad lines", file=sys.stderr)
