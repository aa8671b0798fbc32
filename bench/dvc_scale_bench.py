"""DVC's own cost with many drives: `dvc status` and `dvc repro` (no-op, one changed drive) when the
per-drive `foreach` lists hold 20, 200 or 1,000 drives.

The repo it builds has n2c's per-drive shape (decode -> timeline, and camera frames, one stage instance
per drive each, every instance depending on 15 library files, a library folder, its drive's raw folder
and a params key), but the commands are `cp`, so what is timed is DVC's bookkeeping, not n2c's work:
add the per-drive work (README, Performance) to get a fleet's wall time. The outputs are made once with
a shell loop and recorded in dvc.lock in one pass (`pipeline.scale.fleet.record_stages`, what `n2c fleet`
does), since a first full `dvc repro` of 3,000 stages would only time `cp` 3,000 times; `--dvc-commit-max`
drives or fewer also time `dvc commit --force` of all of them (with 1,000 drives it ran over 25 minutes
and was stopped). A command over `--timeout` seconds is stopped and shown as such.

`fleet no-op` is `n2c fleet repro` with nothing to do: its one check pass over every per-drive instance.

`python -m bench.dvc_scale_bench [--drives 20 200 1000] [--drives-in params|vars] [--keep DIR]`
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from pipeline.scale.fleet import dvc_executable as _dvc

N_LIB = 15  # per-drive stages in dvc.yaml list ~15 library files each
STAGES = {  # name: (input of the drive, output root)
    "decode": ("raw/{d}", "data/decoded/drive={d}"),
    "timeline": ("data/decoded/drive={d}", "data/timeline/drive={d}"),
    "camera_frames": ("raw/{d}", "data/frames/drive={d}"),
}


def build_repo(root: Path, n: int, dvc_commit: bool, drives_in: str = "params") -> dict:
    """A git + DVC repo with `n` drives in n2c's per-drive stage shape, outputs made and committed; the
    drive list in params.yaml (as n2c has it) or, `drives_in="vars"`, in a vars file of its own."""
    run = lambda *a: subprocess.run(a, cwd=root, check=True, capture_output=True)  # noqa: E731
    root.mkdir(parents=True)
    run("git", "init", "-q")
    run("git", "config", "user.email", "bench@n2c")
    run("git", "config", "user.name", "bench")
    run(_dvc(), "init", "-q")
    run(_dvc(), "config", "core.autostage", "false")
    lib = root / "lib"
    (lib / "pkg").mkdir(parents=True)
    for i in range(N_LIB):
        (lib / f"mod{i:02d}.py").write_text(f"# library module {i}\n" + "x = 1\n" * 200)
    for i in range(10):
        (lib / "pkg" / f"sub{i}.py").write_text(f"# sub {i}\n" * 50)
    drives = [f"d{i:04d}" for i in range(n)]
    for d in drives:
        (root / "raw" / d).mkdir(parents=True)
        (root / "raw" / d / "can.log").write_bytes(os.urandom(4096))
    listing = {"drives": {d: {"drive": d} for d in drives}}
    if drives_in == "vars":
        (root / "params.yaml").write_text(yaml.safe_dump({"timeline": {"rate_hz": 50}}))
        (root / "drives.yaml").write_text(yaml.safe_dump(listing))
    else:
        (root / "params.yaml").write_text(yaml.safe_dump({"timeline": {"rate_hz": 50}, **listing}))
    deps = [f"lib/mod{i:02d}.py" for i in range(N_LIB)] + ["lib/pkg"]
    stages = {}
    for name, (src, out) in STAGES.items():
        s, o = src.format(d="${item.drive}"), out.format(d="${item.drive}")
        stages[name] = {"foreach": "${drives}", "do": {
            "cmd": f"mkdir -p {o} && cp -r {s}/. {o}/", "deps": deps + [s],
            "params": ["timeline.rate_hz"], "outs": [o]}}
    top = {"vars": ["drives.yaml"]} if drives_in == "vars" else {}
    (root / "dvc.yaml").write_text(yaml.safe_dump({**top, "stages": stages}, sort_keys=False))
    for src, out in STAGES.values():  # the outputs, as the commands would make them
        for d in drives:
            shutil.copytree(root / src.format(d=d), root / out.format(d=d))
    from pipeline.scale.fleet import record_stages

    out = {}
    names = [f"{s}@{d}" for s in STAGES for d in drives]
    if dvc_commit:
        t0 = time.perf_counter()
        run(_dvc(), "commit", "-f", "-q")
        out["dvc_commit_s"] = round(time.perf_counter() - t0, 1)
        (root / "dvc.lock").unlink()
    t0 = time.perf_counter()
    record_stages(root, names)
    out["record_stages_s"] = round(time.perf_counter() - t0, 1)
    run("git", "add", "-A")
    run("git", "commit", "-q", "-m", "bench repo")
    return out


def timed(root: Path, *cmd: str, timeout: float = 1800) -> dict:
    """Wall seconds and peak resident MiB of one command (GNU time); s None when stopped at `timeout`."""
    t0 = time.perf_counter()
    try:
        p = subprocess.run(["/usr/bin/time", "-f", "PEAK_KB %M", *cmd], cwd=root, capture_output=True,
                           text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"s": None, "peak_mib": None, "out": "", "stopped_after_s": timeout}
    wall = time.perf_counter() - t0
    if p.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed in {root}:\n{p.stdout}\n{p.stderr}")
    peak = [ln for ln in p.stderr.splitlines() if ln.startswith("PEAK_KB")]
    return {"s": round(wall, 2), "peak_mib": round(int(peak[-1].split()[1]) / 1024) if peak else None,
            "out": p.stdout}


def measure(n: int, keep: Path | None, dvc_commit: bool, timeout: float, drives_in: str = "params") -> dict:
    tmp = Path(tempfile.mkdtemp(prefix=f"dvcscale{n}_", dir=keep))
    root = tmp / "repo"
    r = {"drives": n, "stages": n * len(STAGES), "drives_in": drives_in,
         **build_repo(root, n, dvc_commit, drives_in)}
    r["status_noop"] = timed(root, _dvc(), "status", timeout=timeout)
    fleet = ("from pipeline.scale.fleet import fleet_repro; "
             f"fleet_repro('.', stages={list(STAGES)!r}, log=lambda m: None)")
    r["fleet_noop"] = timed(root, sys.executable, "-c", fleet, timeout=timeout)  # n2c fleet's check pass
    r["repro_noop"] = timed(root, _dvc(), "repro", timeout=timeout)
    (root / "raw" / "d0000" / "can.log").write_bytes(os.urandom(4096))
    changed = timed(root, _dvc(), "repro", timeout=timeout)
    r["repro_one_changed"] = changed
    ran = changed["out"].count("Running stage")
    r["repro_one_changed"]["stages_run"] = ran
    r["repro_one_stage"] = timed(root, _dvc(), "repro", "-s", "timeline@d0001", "--force", timeout=timeout)
    for k in ("status_noop", "fleet_noop", "repro_noop", "repro_one_changed", "repro_one_stage"):
        r[k].pop("out")
    if keep is None:
        shutil.rmtree(tmp, ignore_errors=True)
    return r


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drives", type=int, nargs="+", default=[20, 200, 1000])
    ap.add_argument("--keep", type=Path, help="build the repos under DIR and keep them")
    ap.add_argument("--dvc-commit-max", type=int, default=200, help="time dvc commit up to this many drives")
    ap.add_argument("--timeout", type=float, default=1800, help="stop a command after this many seconds")
    ap.add_argument("--drives-in", choices=["params", "vars"], default="params",
                    help="where the drive list lives: params.yaml (as in n2c) or a vars file of its own")
    a = ap.parse_args(argv)
    where = "params.yaml" if a.drives_in == "params" else "a vars file"
    print(f"DVC bookkeeping with N drives x {len(STAGES)} per-drive stages, {N_LIB + 1} library deps "
          f"each (commands are cp), the drive list in {where}")
    print(f"{'drives':>7} {'stages':>7} {'lock, 1 pass':>12} {'dvc commit':>10} {'status':>9} "
          f"{'fleet no-op':>11} {'repro no-op':>12} {'1 changed':>10} {'-s 1 stage':>10} {'peak':>8}")
    rows = []

    def sec(v: dict | float | None, w: int) -> str:
        s = v.get("s") if isinstance(v, dict) else v
        if s is None:
            stopped = v.get("stopped_after_s") if isinstance(v, dict) else None
            return (f">{stopped:.0f}s" if stopped else "-").rjust(w)
        return f"{s:.1f}s".rjust(w)

    for n in a.drives:
        r = measure(n, a.keep, n <= a.dvc_commit_max, a.timeout, a.drives_in)
        rows.append(r)
        peak = max(r[k]["peak_mib"] or 0 for k in ("status_noop", "repro_noop", "repro_one_changed"))
        print(f"{n:7,d} {r['stages']:7,d} {sec(r['record_stages_s'], 12)} {sec(r.get('dvc_commit_s'), 10)} "
              f"{sec(r['status_noop'], 9)} {sec(r['fleet_noop'], 11)} {sec(r['repro_noop'], 12)} "
              f"{sec(r['repro_one_changed'], 10)} "
              f"{sec(r['repro_one_stage'], 10)} {peak:6,d} MiB"
              f"   ({r['repro_one_changed']['stages_run']} stages rerun)", flush=True)
    return {"runs": rows}


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.exit(0)
