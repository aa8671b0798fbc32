"""Simulator bench: simulated seconds per wall-clock second, for the dynamics, the CAN recording and the
whole drive (CAN + camera at the default 200 x 66 + GNSS + files); and the front camera alone: frames
rendered per second on one core at 200 x 66 in the `shadows` lighting, against the recorded camera rate."""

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
    from pipeline.vehicle.signal_map import load_vehicle

    vehicle = load_vehicle(ROOT / "dbc/kia_soul_ev/vehicle.yaml")
    rec = RecordingParams()
    t = time.perf_counter()
    res = simulate_drive(generate_road("train"),
                         VehicleParams.from_dict(vehicle.constants, ignore_unknown=True),
                         "normal", duration_s=duration_s, seed=1)
    t_dyn = time.perf_counter() - t
    t = time.perf_counter()
    rng = np.random.default_rng(0)
    frames, _ = encode_can(res, vehicle, rec, rng)
    inject_faults(frames, rec, rng)
    t_can = time.perf_counter() - t
    cam_fps = _camera_fps(res, rec)
    spec = DriveSpec(scenario="train", seed=1, duration_s=duration_s, start_utc="2020-06-01T09:00:00Z")
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        simulate_and_record("bench", spec, vehicle, rec, Path(tmp) / "d", dataset="kia")
        t_all = time.perf_counter() - t
    out = {"simulated_s": duration_s, "dynamics_x_realtime": round(duration_s / t_dyn),
           "dynamics_plus_can_x_realtime": round(duration_s / (t_dyn + t_can)),
           "whole_drive_x_realtime": round(duration_s / t_all, 1), "can_frames": len(frames),
           "camera_fps": round(cam_fps), "camera_x_realtime": round(cam_fps / rec.camera_hz, 1)}
    print(f"sim bench: {duration_s:.0f} s drive: dynamics {out['dynamics_x_realtime']}x real time, "
          f"dynamics+CAN {out['dynamics_plus_can_x_realtime']}x, whole drive with camera "
          f"{out['whole_drive_x_realtime']}x", flush=True)
    print(f"  camera alone: {out['camera_fps']} frames/s on one core at 200 x 66 (shadows) = "
          f"{out['camera_x_realtime']}x the {rec.camera_hz:g} Hz camera", flush=True)
    return out


def _camera_fps(res, rec, frames: int = 400) -> float:
    """Frames per second of one RoadScene rendering the driven poses at the camera rate (one process)."""
    from pipeline.sim.camera import CameraParams, Lighting, RoadScene

    road, truth = res.road, res.truth
    step = max(1, round(1.0 / (rec.camera_hz * res.meta["dt_s"])))
    pose = truth.select("x_m", "y_m", "yaw_rad").to_numpy()[::step][:frames]
    scene = RoadScene(road.x_m, road.y_m, road.heading_rad, road.lane_width_m, Lighting("shadows", seed=1))
    cam = CameraParams(**rec.camera)
    scene.render(*pose[0], cam)  # warm-up: the per-camera precomputation
    t = time.perf_counter()
    n = sum(1 for _ in scene.render_many(pose[:, 0], pose[:, 1], pose[:, 2], cam))
    return n / (time.perf_counter() - t)


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
