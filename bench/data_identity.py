"""Same commit, same bytes: the data stages (simulate up to windows and camera frames) built twice, each in
a fresh copy of the checkout with an empty DVC cache, and every output hash compared between the two
builds and with the committed dvc.lock.

`python -m bench.data_identity [--profile smoke|tiny] [--json]`

With the profile dvc.lock was made with (smoke, the default) a match with dvc.lock shows that this machine
and this requirements.lock reproduce the committed data; a match between the two builds alone shows the
stages are deterministic here. Prints one line per output that differs, then a summary (JSON with --json).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
TARGETS = ("windows", "camera_frames", "udacity_camera_frames")  # everything before training, upstream too
DATA_STAGES = ("simulate", "decode", "timeline", "camera_frames", "udacity_timeline",
               "udacity_camera_frames", "windows")


def _repo_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                         capture_output=True, check=True).stdout.decode()
    return [f for f in out.split("\0") if f and (ROOT / f).is_file()]


def out_hashes(lock: dict) -> dict[str, str]:
    """`stage -> md5` of every output of the data stages in a parsed dvc.lock."""
    out = {}
    for name, st in (lock.get("stages") or {}).items():
        if name.split("@")[0] in DATA_STAGES:
            for o in st.get("outs", []):
                out[f"{name}:{o['path']}"] = o.get("md5", "")
    return out


def build(dst: Path, profile: str) -> tuple[dict[str, str], float]:
    """A fresh copy with its own empty cache; `dvc repro` of the data stages; their output hashes."""
    from pipeline.project.profiles import apply_profile

    for f in _repo_files():
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst / f)
    (dst / "dvc.lock").unlink(missing_ok=True)
    if profile != "smoke":
        apply_profile(dst / "params.yaml", dst / "profiles" / f"{profile}.yaml")
    subprocess.run(["git", "init", "-q"], cwd=dst, check=True)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    t0 = time.perf_counter()
    proc = subprocess.run([str(Path(sys.executable).parent / "dvc"), "repro", *TARGETS], cwd=dst, env=env,
                          capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"dvc repro failed in {dst}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return out_hashes(yaml.safe_load((dst / "dvc.lock").read_text())), time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="smoke", help="smoke (dvc.lock's profile) or tiny (faster)")
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    args = ap.parse_args(argv)
    committed = out_hashes(yaml.safe_load((ROOT / "dvc.lock").read_text()))
    with tempfile.TemporaryDirectory(prefix="n2c-identity-") as tmp:
        a, ta = build(Path(tmp) / "a", args.profile)
        b, tb = build(Path(tmp) / "b", args.profile)
    differ = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    vs_lock = sorted(k for k in a if committed.get(k) != a[k]) if args.profile == "smoke" else None
    for k in differ:
        print(f"builds differ: {k}  {a.get(k)} != {b.get(k)}")
    for k in vs_lock or []:
        print(f"differs from dvc.lock: {k}  {a[k]} != {committed.get(k)}")
    summary = {"profile": args.profile, "outputs": len(a), "builds_identical": not differ,
               "matches_dvc_lock": None if vs_lock is None else not vs_lock,
               "build_s": [round(ta, 1), round(tb, 1)]}
    print(json.dumps(summary) if args.json else
          f"{summary['outputs']} data-stage outputs ({args.profile}): two builds "
          f"{'identical' if not differ else f'differ in {len(differ)}'}"
          + ("" if vs_lock is None else
             f"; {'all match' if not vs_lock else f'{len(vs_lock)} differ from'} the committed dvc.lock")
          + f" ({ta:.0f} s, {tb:.0f} s)")
    return 1 if differ or vs_lock else 0


if __name__ == "__main__":
    sys.exit(main())
