"""DVC stage `simulate`: the embedded default data, simulated KIA Soul EV drives and Udacity-format drives,
written under data/sim/ (the datasets `kia` and `udacity` read them there; no user data lives there)."""

import sys

import yaml
from _params import ROOT, params

from pipeline.project.dataset_config import SIM_ROOT
from pipeline.sim.recorder import DriveSpec, RecordingParams, simulate_and_record, simulate_udacity
from pipeline.vehicle.signal_map import load_vehicle, vehicle_map_path


def main() -> None:
    p = params()["simulate"]
    vehicle = load_vehicle(ROOT / p["kia_vehicle"])
    rec = RecordingParams.from_dict(p["recording"])
    for name, spec in p["kia"].items():
        meta = simulate_and_record(name, DriveSpec.from_dict(name, spec), vehicle, rec,
                                   ROOT / SIM_ROOT / "kia" / name, dataset="kia", dt_s=p["dt_s"])
        print(f"kia/{name}: {meta['duration_s']:.0f} s, {meta['distance_m']:.0f} m, "
              f"{meta['can']['lines_written']:,} CAN lines, {meta['camera']['frames']} frames",
              file=sys.stderr)
    mkz = yaml.safe_load(vehicle_map_path(ROOT / p["udacity_vehicle"]).read_text())["constants"]
    for name, spec in p.get("udacity", {}).items():
        meta = simulate_udacity(name, DriveSpec.from_dict(name, spec), mkz, p["udacity_export"],
                                ROOT / SIM_ROOT / "udacity" / name, dt_s=p["dt_s"])
        print(f"udacity/{name}: {meta['duration_s']:.0f} s (Udacity export format)", file=sys.stderr)


if __name__ == "__main__":  # the camera renderer's worker processes import this module
    main()
