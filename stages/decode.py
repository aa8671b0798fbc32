"""DVC stage `decode@<dataset>-<drive>`: a drive's CAN log -> data/decoded/<dataset>/drive=<drive>/
(one Parquet per message, decode_report.json, and can_quality.json for the quality stage)."""

import sys

from _params import ROOT, drive

from pipeline.ingest.drive import decode_drive
from pipeline.quality.can_drive import can_quality_drive
from pipeline.vehicle.signal_map import load_vehicle

dataset, name = sys.argv[1], sys.argv[2]
spec = drive(dataset, name)
raw, out, vehicle = (ROOT / spec.drive_dir(name), ROOT / "data/decoded" / dataset / f"drive={name}",
                     load_vehicle(ROOT / spec.vehicle))
rep = decode_drive(raw, vehicle, out, log_name=spec.log_name)
can_quality_drive(raw, vehicle, out, log_name=spec.log_name)
for w in dict.fromkeys(rep["dbc_warnings"] + rep["decode"].get("warnings", [])):  # each once, in order
    print(f"warning: {dataset}/{name}: {w}", file=sys.stderr)
print(f"{dataset}/{name}: {rep['frames_read']:,} frames, {rep['decode']['decoded']:,} decoded, "
      f"{sum(p['bad'] for p in rep['parse'])} bad lines", file=sys.stderr)
