"""Timeline + windows benchmark: one hour of a KIA Soul EV drive, 11 channels at 10-100 Hz, 50 Hz grid.

Runs the work in a child process (so peak RSS is that of the work alone) and prints the wall time of
each stage: build_timeline (resample 11 channels + 30 fps frame join + pose), write_timeline, windows
(make_windows + windows_table), fit_norm, write_windows (train/test/norm.json), load_windows (torch).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
YAML = ROOT / "dbc" / "kia_soul_ev" / "vehicle.yaml"
T0 = 1_700_000_000_000_000_000
RATES_HZ = {"wheel_speed_fl": 50, "wheel_speed_fr": 50, "wheel_speed_rl": 50, "wheel_speed_rr": 50,
            "steering_wheel_angle": 100, "throttle": 100, "brake": 50, "steering_torque": 100,
            "yaw_rate": 50, "accel_lon": 50, "accel_lat": 10}


def synthetic_drive(vehicle, hours: float, seed: int):
    """Decoded (pre-SI) channels with 2 % timing jitter, a few dropouts, frames and pose."""
    rng = np.random.default_rng(seed)
    dur = hours * 3600.0
    out = {}
    for name, hz in RATES_HZ.items():
        ch = vehicle.channels[name]
        n = int(dur * hz)
        t = T0 + (np.arange(n) * (1e9 / hz) + rng.normal(0, 0.02e9 / hz, n)).astype(np.int64)
        s = (t - T0) / 1e9
        lo, hi = ch.range
        si = lo + (hi - lo) * (0.5 + 0.45 * np.sin(2 * np.pi * s / rng.uniform(5, 60)))
        keep = rng.random(n) > 0.001  # rare dropped frames
        out[name] = (t[keep], np.asarray(ch.from_si(si[keep])))
    frames = T0 + (np.arange(int(dur * 30)) * (1e9 / 30)).astype(np.int64)
    pt = T0 + (np.arange(int(dur * 50)) * 2e7).astype(np.int64)
    ps = (pt - T0) / 1e9
    pose = (pt, 100 * np.cos(ps / 60), 100 * np.sin(ps / 60), ps / 60 + np.pi / 2)
    return out, frames, pose


def child(args) -> dict:
    import polars as pl
    import torch  # noqa: F401  (imported before timing: load_windows imports it lazily)

    from pipeline.dataset.norm import fit_norm
    from pipeline.timeline import timeline, windows
    from pipeline.vehicle.signal_map import load_vehicle

    veh = load_vehicle(YAML)
    chans = dict(veh.channels)
    # accel_lat: the 10 Hz one
    chans["accel_lat"] = dataclasses.replace(chans["accel_lat"], resample="hold", stale_s=0.25)
    veh = dataclasses.replace(veh, channels=chans)
    timings = {}
    t = time.perf_counter()
    data, frames, pose = synthetic_drive(veh, args.hours, 0)
    timings["generate_s"] = time.perf_counter() - t
    work = Path(args.work)

    t = time.perf_counter()
    tl, rep = timeline.build_timeline(data, veh, rate_hz=50, frames_t_ns=frames, frame_tol_ns=20_000_000,
                                      pose=pose)
    timings["build_timeline_s"] = time.perf_counter() - t
    t = time.perf_counter()
    timeline.write_timeline(tl, work / "timeline" / "part.parquet", report=rep, vehicle=veh)
    timings["write_timeline_s"] = time.perf_counter() - t

    t = time.perf_counter()
    starts = windows.make_windows(tl, length=args.length, stride=args.stride)
    split = int(starts.size * 0.8)  # one drive here: cut it in two pseudo-drives by time for the split
    train = windows.windows_table(tl, starts[:split], drive="a", length=args.length)
    test = windows.windows_table(tl, starts[split:], drive="b", length=args.length)
    timings["windows_s"] = time.perf_counter() - t
    t = time.perf_counter()
    norm = fit_norm(train)
    timings["fit_norm_s"] = time.perf_counter() - t
    t = time.perf_counter()
    paths = windows.write_windows(train, test, norm, work / "windows", meta={"stride": args.stride})
    timings["write_windows_s"] = time.perf_counter() - t
    del train, test
    t = time.perf_counter()
    X, Y = windows.load_windows(paths["train"], norm)
    timings["load_windows_s"] = time.perf_counter() - t
    total = sum(v for k, v in timings.items() if k != "generate_s")
    return {
        "hours": args.hours, "grid_rows": rep.grid_rows, "timeline_rows": tl.height, "segments": rep.segments,
        "channel_samples": int(sum(v[0].size for v in data.values())), "windows": int(starts.size),
        "length": args.length, "stride": args.stride, "X_shape": list(X.shape), "Y_shape": list(Y.shape),
        "train_parquet_mib": round(paths["train"].stat().st_size / 2**20, 1),
        **{k: round(v, 3) for k, v in timings.items()}, "total_s": round(total, 3),
        "polars_threads": pl.thread_pool_size(),
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--length", type=int, default=50)
    ap.add_argument("--stride", type=int, default=1)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--work", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(args)))
        return {}
    with tempfile.TemporaryDirectory(prefix="n2c-tlbench-") as work:
        cmd = [sys.executable, "-m", "bench.timeline_bench", "--child", "--work", work,
               "--hours", str(args.hours), "--length", str(args.length), "--stride", str(args.stride)]
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
        _, status, ru = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        out, err = proc.stdout.read().decode(), proc.stderr.read().decode()
        if status != 0:
            raise SystemExit(f"timeline bench failed ({status}):\n{err}")
    result = json.loads(out.strip().splitlines()[-1])
    result["process_wall_s"] = round(wall, 3)
    result["peak_rss_mib"] = round(ru.ru_maxrss / 1024)
    print(f"timeline bench: {result['hours']} h, {result['channel_samples']:,} samples -> "
          f"{result['timeline_rows']:,} "
          f"rows, {result['windows']:,} windows of {result['length']}: pipeline {result['total_s']:.2f} s "
          f"(process {wall:.2f} s), peak {result['peak_rss_mib']} MiB")
    return result


if __name__ == "__main__":
    r = main()
    if r:
        print(json.dumps(r, indent=2))
