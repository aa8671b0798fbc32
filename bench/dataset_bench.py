"""Dataset bench: decode + timeline + windows for one simulated hour of KIA driving (2 drives: 45 + 15 min).

Generates the raw CAN logs and GNSS with the simulator (no camera: rendering is not what is measured),
then runs the three stages' library functions in one child process and reports wall time per step
and the process's peak memory (VmHWM).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DRIVES = {"train_01": ("train", 2700.0), "test_01": ("test", 900.0)}


def generate(work: Path) -> int:
    """Raw can.log + gnss.csv for each drive; returns the number of CAN lines written."""
    import numpy as np

    from pipeline.sim.recorder import RecordingParams, encode_can, inject_faults, record_gnss
    from pipeline.sim.road import generate_road
    from pipeline.sim.simulate import simulate_drive
    from pipeline.sim.vehicle import VehicleParams
    from pipeline.vehicle.signal_map import load_vehicle

    vehicle = load_vehicle(ROOT / "dbc/kia_soul_ev/vehicle.yaml")
    rec = RecordingParams()
    lines = 0
    for i, (name, (scenario, duration)) in enumerate(DRIVES.items()):
        road = generate_road(scenario, length_m=40_000.0)
        res = simulate_drive(road, VehicleParams.from_dict(vehicle.constants, ignore_unknown=True), "normal",
                             duration_s=duration, seed=i)
        rng = np.random.default_rng(i)
        frames, _ = encode_can(res, vehicle, rec, rng)
        log, faults = inject_faults(frames, rec, rng)
        d = work / "raw" / name
        d.mkdir(parents=True)
        (d / "can.log").write_bytes(log)
        record_gnss(res, rec, rng).write_csv(d / "gnss.csv")
        lines += faults["lines_written"]
    return lines


def run_stages(work: str) -> None:
    """The child process: the decode, timeline and windows stages' functions, timed."""
    from pipeline.core.startup import preload_can_without_mf4

    preload_can_without_mf4()
    from pipeline.dataset.build import windows_dataset
    from pipeline.ingest.drive import decode_drive
    from pipeline.timeline.drive import timeline_drive
    from pipeline.vehicle.signal_map import load_vehicle

    w = Path(work)
    vehicle = load_vehicle(ROOT / "dbc/kia_soul_ev/vehicle.yaml")
    times: dict[str, float] = {"decode": 0.0, "timeline": 0.0}
    for name in DRIVES:
        t = time.perf_counter()
        decode_drive(w / "raw" / name, vehicle, w / "decoded" / f"drive={name}")
        times["decode"] += time.perf_counter() - t
        t = time.perf_counter()
        timeline_drive(w / "decoded" / f"drive={name}", w / "raw" / name, vehicle,
                       w / "timeline" / f"drive={name}",
                       rate_hz=50.0, frame_tol_s=0.025, pose_stale_s=0.5, drive=name)
        times["timeline"] += time.perf_counter() - t
    t = time.perf_counter()
    rep = windows_dataset(w / "timeline", w / "windows", length=50, stride=10, test_drives=["test_*"],
                          inputs=["speed_mps", "steer_rad"], targets=["throttle", "brake", "torque"])
    times["windows"] = time.perf_counter() - t
    print(json.dumps({"times_s": times, "windows": rep["train_windows"] + rep["test_windows"]}))


def main(argv: list[str] | None = None) -> dict:
    work = Path(tempfile.mkdtemp(prefix="n2c-dsbench-"))
    t = time.perf_counter()
    lines = generate(work)
    print(f"dataset bench: 1 h of driving, {lines:,} CAN lines generated in "
          f"{time.perf_counter() - t:.1f} s", flush=True)
    cmd = [sys.executable, str(ROOT / "bench/_peak.py"), "bench.dataset_bench", "--child", str(work)]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    child = json.loads(proc.stdout.strip().splitlines()[-1])
    peak = [int(x.split()[1]) for x in proc.stderr.splitlines() if x.startswith("PEAK_KB ")][-1] / 1024
    steps = ", ".join(f"{k} {v:.1f} s" for k, v in child["times_s"].items())
    print(f"  decode+timeline+windows: {wall:.1f} s wall (whole process; {steps}), peak {peak:.0f} MiB, "
          f"{child['windows']:,} windows", flush=True)
    import shutil

    shutil.rmtree(work, ignore_errors=True)
    return {"can_lines": lines, "wall_s": round(wall, 2), "peak_mib": round(peak), **child}


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        run_stages(sys.argv[2])
    else:
        print(json.dumps(main(), indent=2))
