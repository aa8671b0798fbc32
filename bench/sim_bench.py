"""Simulator bench: simulated seconds per wall-clock second, for the dynamics, the CAN recording and the
whole drive (CAN + camera at the default 200 x 66 + GNSS + files)."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(duration_s: float = 300.0) -> dict:
    from pipeline.sim.recorder import (
        DriveSpec,
        RecordingParams,
        encode_can,
        inject_faults,
        simulate_and_record,
    )
    from pipeline.sim.road import generate_road
    from pipeline.sim.simulate import simulate_drive
    from pipeline.sim.vehicle import VehicleParams
    from pipeline.vehicles import load_vehicle

    vehicle = load_vehicle(ROOT / "dbc/kia_soul_ev/vehicle.yaml")
    rec = RecordingParams()
    t = time.perf_counter()
    res = simulate_drive(generate_road("train"), VehicleParams.from_dict(vehicle.constants, ignore_unknown=True),
                         "normal", duration_s=duration_s, seed=1)
    t_dyn = time.perf_counter() - t
    t = time.perf_counter()
    rng = np.random.default_rng(0)
    frames, _ = encode_can(res, vehicle, rec, rng)
    inject_faults(frames, rec, rng)
    t_can = time.perf_counter() - t
    spec = DriveSpec(scenario="train", seed=1, duration_s=duration_s, start_utc="2020-06-01T09:00:00Z")
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        simulate_and_record("bench", spec, vehicle, rec, Path(tmp) / "d", dataset="kia")
        t_all = time.perf_counter() - t
    out = {"simulated_s": duration_s, "dynamics_x_realtime": round(duration_s / t_dyn),
           "dynamics_plus_can_x_realtime": round(duration_s / (t_dyn + t_can)),
           "whole_drive_x_realtime": round(duration_s / t_all, 1), "can_frames": len(frames)}
    print(f"sim bench: {duration_s:.0f} s drive: dynamics {out['dynamics_x_realtime']}x real time, "
          f"dynamics+CAN {out['dynamics_plus_can_x_realtime']}x, whole drive with camera "
          f"{out['whole_drive_x_realtime']}x", flush=True)
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
