"""ROS bag bench: `n2c udacity export` and the udacity_camera_frames extraction (200 x 66) of Udacity bags.

Generates a simulated drive as a Udacity export with a 640 x 480 centre camera (pipeline.sim.udacity_export),
writes it as (a) a bag of the JPEGs (CompressedImage, as the Udacity bags) and (b) a bag of raw rgb8
frames (sensor_msgs/Image), both with the dbw_mkz reports (udacity.rosbag_write); the drive is long enough
for the raw bag to be about `--gb` GB (both bags hold the same frames). Then, each in a fresh process whose
peak RSS (VmHWM, bench/_peak.py) is measured: (i) `n2c udacity export` of the bag, (ii) the frames
extraction of the udacity_camera_frames stage (pipeline.udacity.rosbag_read.drive_frames, params.yaml's
camera_frames size and udacity_bags options). Prints bag size, messages, frames/s (whole process wall
time), peak RSS and bag size / peak RSS; everything is written under a temp dir, deleted at the end.
(The child's ru_maxrss is kept in the JSON too, but it counts the bench's own pages at fork: VmHWM is the
figure printed.)
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WIDTH, HEIGHT, CAMERA_HZ = 640, 480, 20.0
RAW_FRAME_BYTES = WIDTH * HEIGHT * 3 + 150  # rgb8 data + message header and record overhead
DEFAULT_GB, QUICK_GB = 1.5, 0.1


def generate(work: Path, gb: float) -> dict:
    """The export (640 x 480 JPEGs) and its two bags; returns sizes and timings."""
    from pipeline.sim.camera import CameraParams
    from pipeline.sim.road import generate_road
    from pipeline.sim.simulate import simulate_drive
    from pipeline.sim.udacity_export import write_udacity_drive
    from pipeline.sim.vehicle import VehicleParams
    from pipeline.udacity.rosbag_write import write_udacity_bags
    from pipeline.vehicle.signal_map import load_vehicle

    frames = max(20, round(gb * 1e9 / RAW_FRAME_BYTES))
    duration = frames / CAMERA_HZ
    vehicle = load_vehicle(ROOT / "dbc/lincoln_mkz/vehicle.yaml")
    t = time.perf_counter()
    sim = simulate_drive(generate_road("train", seed=5, length_m=max(2000.0, 40.0 * duration)),
                         VehicleParams.from_dict(vehicle.constants), "normal", duration_s=duration, seed=5)
    export = work / "export"
    write_udacity_drive(sim, export, camera=CameraParams(width=WIDTH, height=HEIGHT), seed=5, jpeg_quality=90)
    out = {"duration_s": duration, "export_s": time.perf_counter() - t}
    for kind, raw in (("jpeg", False), ("raw", True)):
        t = time.perf_counter()
        write_udacity_bags(export, work / kind, raw_images=raw, name=kind)
        out[f"{kind}_write_s"] = time.perf_counter() - t
    shutil.rmtree(export)
    return out


def measured(args: list[str]) -> tuple[float, float, float, str]:
    """`python -m args...` as a fresh process: (wall s, peak RSS MiB from its VmHWM, its ru_maxrss MiB,
    stdout)."""
    cmd = [sys.executable, str(ROOT / "bench/_peak.py"), *args]
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, cwd=ROOT, text=True)
        _, status, ru = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{stderr}")
    peak = [int(line.split()[1]) for line in stderr.splitlines() if line.startswith("PEAK_KB ")]
    return wall, peak[-1] / 1024 if peak else float("nan"), ru.ru_maxrss / 1024, stdout


def frames_child(bag_dir: str, out: str) -> None:
    """The udacity_camera_frames stage's work on a bag folder (its params), timed; prints JSON."""
    import yaml

    from pipeline.udacity.rosbag_read import BagOptions, drive_frames

    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    f = p["camera_frames"]
    t = time.perf_counter()
    _, rep = drive_frames(bag_dir, out, size=(f["width"], f["height"]), shard_frames=f["shard_frames"],
                          options=BagOptions.from_params(p.get("udacity_bags")))
    print(json.dumps({"frames": rep["frames_decoded"], "expected": rep["frames_expected"],
                      "size": [f["width"], f["height"]], "work_s": time.perf_counter() - t}))


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gb", type=float, default=DEFAULT_GB, help="size of the raw bag in GB (default 1.5)")
    ap.add_argument("--quick", action="store_true", help=f"a ~{QUICK_GB} GB raw bag")
    ap.add_argument("--child-frames", nargs=2, metavar=("BAG_DIR", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child_frames:
        frames_child(*args.child_frames)
        return {}
    gb = QUICK_GB if args.quick else args.gb
    load0 = os.getloadavg()
    work = Path(tempfile.mkdtemp(prefix="n2c-bagbench-"))
    try:
        gen = generate(work, gb)
        print(f"rosbag bench: {gen['duration_s']:.0f} s of driving, {WIDTH}x{HEIGHT} @ {CAMERA_HZ:g} Hz; "
              f"export rendered in {gen['export_s']:.1f} s, bags written in "
              f"{gen['jpeg_write_s']:.1f} s (JPEG) and {gen['raw_write_s']:.1f} s (raw)", flush=True)
        result: dict = {"raw_gb_asked": gb, **{k: round(v, 2) for k, v in gen.items()}}
        for kind in ("jpeg", "raw"):
            bag = work / kind / f"{kind}.bag"
            size_mib = bag.stat().st_size / 2**20
            wall, peak, maxrss, out = measured(["pipeline.cli", "udacity", "export", str(bag.parent),
                                                "--out", str(work / "x"), "--quiet"])
            m = re.search(r"([\d,]+) messages .*camera\.csv ([\d,]+)", out)
            if m is None:
                raise SystemExit(f"unexpected `n2c udacity export` output: {out!r}")
            messages, frames = (int(g.replace(",", "")) for g in m.groups())
            shutil.rmtree(work / "x")
            fwall, fpeak, fmaxrss, fout = measured(["bench.rosbag_bench", "--child-frames", str(bag.parent),
                                                    str(work / "f")])
            fr = json.loads(fout.strip().splitlines()[-1])
            shutil.rmtree(work / "f")
            r = {"bag_mib": round(size_mib, 1), "messages": messages, "frames": frames,
                 "export": {"wall_s": round(wall, 2), "frames_per_s": round(frames / wall, 1),
                            "peak_rss_mib": round(peak), "ru_maxrss_mib": round(maxrss),
                            "bag_over_peak": round(size_mib / peak, 2)},
                 "frames_200x66": {"wall_s": round(fwall, 2), "work_s": round(fr["work_s"], 2),
                                   "frames_per_s": round(fr["frames"] / fwall, 1),
                                   "peak_rss_mib": round(fpeak), "bag_over_peak": round(size_mib / fpeak, 2)}}
            result[kind] = r
            print(f"  {kind:4s} bag {size_mib:,.1f} MiB, {messages:,} messages, {frames:,} frames")
            for what, x in (("n2c udacity export", r["export"]), ("frames -> 200x66", r["frames_200x66"])):
                print(f"    {what:18s} {x['frames_per_s']:7,.1f} frames/s ({x['wall_s']:.1f} s process), "
                      f"peak RSS {x['peak_rss_mib']:,} MiB, bag / peak RSS {x['bag_over_peak']:.2f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    load1 = os.getloadavg()
    result["loadavg_1m_before_after"] = [round(load0[0], 2), round(load1[0], 2)]
    result["cpus"] = os.cpu_count()
    print(f"  load average (1 min) {load0[0]:.2f} before, {load1[0]:.2f} after, on {os.cpu_count()} CPUs")
    return result


if __name__ == "__main__":
    r = main()
    if r:
        print(json.dumps(r, indent=2))
