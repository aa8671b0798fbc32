"""The per-drive stages of 16 simulated KIA drives (the tiny profile's sizes, plus its 2 Udacity drives) on
each engine: local serial, a local pool of 2, a 2-worker Ray cluster started for the run, against plain
`dvc repro` of the same stages (serial). Wall time, peak
memory of the whole process tree (the Ray daemons included) and whether every engine wrote the same bytes.

`python -m bench.fleet_bench [--drives 16] [--keep DIR]`
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("data/decoded", "data/timeline", "data/frames")
RUNS = (("dvc", 1, "dvc repro"), ("local", 1, "local serial"), ("local", 2, "local pool of 2"),
        ("ray", 2, "ray, 2 workers"))


def _repo_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                         capture_output=True, check=True).stdout.decode()
    return [f for f in out.split("\0") if f and (ROOT / f).is_file()]


def build(dst: Path, n: int) -> None:
    """A copy of the repo on the tiny profile with `n` KIA drives (the last two held out), simulated."""
    from pipeline.project.dataset_edit import sync_foreach
    from pipeline.project.params_file import flow, load_roundtrip, save_roundtrip
    from pipeline.project.profiles import apply_profile

    for f in _repo_files():
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst / f)
    (dst / "dvc.lock").unlink(missing_ok=True)
    apply_profile(dst / "params.yaml", dst / "profiles/tiny.yaml")
    doc = load_roundtrip(dst / "params.yaml")
    names = [f"train_{i:02d}" for i in range(1, n - 1)] + ["test_01", "test_02"]
    for i, d in enumerate(names):
        doc["simulate"]["kia"][d] = flow({
            "scenario": d.split("_")[0], "seed": 100 + i, "duration_s": 20, "length_m": 600,
            "start_utc": f"2020-06-{1 + i // 8:02d}T{9 + i % 8:02d}:00:00Z"})
    for d in list(doc["simulate"]["kia"]):
        if d not in names:
            del doc["simulate"]["kia"][d]
    doc["datasets"]["kia"]["drives"] = flow(names)
    sync_foreach(doc)
    save_roundtrip(doc, dst / "params.yaml")
    subprocess.run(["git", "init", "-q"], cwd=dst, check=True)
    subprocess.run([_exe("dvc"), "repro", "-q", "simulate"], cwd=dst, check=True, capture_output=True)


def _exe(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def _tree_rss(pid: int) -> int:
    import psutil

    try:
        p = psutil.Process(pid)
        procs = [p, *p.children(recursive=True)]
    except psutil.Error:
        return 0
    total = 0
    for q in procs:
        try:
            total += q.memory_info().rss
        except psutil.Error:
            pass
    return total


def timed_run(repo: Path, engine: str, workers: int) -> tuple[float, int, str]:
    """Wall seconds, peak resident bytes of the process tree, stderr of one `n2c fleet repro` (or, for
    engine "dvc", of `dvc repro` of the per-drive stages)."""
    from pipeline.scale.fleet import PER_DRIVE_STAGES

    cmd = ([_exe("dvc"), "repro", *PER_DRIVE_STAGES] if engine == "dvc" else  # the peer: DVC itself, serial
           [_exe("n2c"), "fleet", "repro", "--engine", engine, "--workers", str(workers), "--drives-only"])
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    peak = [0]

    def sample() -> None:
        while p.poll() is None:
            peak[0] = max(peak[0], _tree_rss(p.pid))
            time.sleep(0.05)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    _, err = p.communicate()
    th.join()
    if p.returncode:
        raise RuntimeError(f"{' '.join(cmd[:3])} ({engine}) failed:\n{err[-3000:]}")
    return time.perf_counter() - t0, peak[0], err


def digest(repo: Path) -> str:
    h = hashlib.sha256()
    for sub in LAYERS:
        for f in sorted((repo / sub).rglob("*")):
            if f.is_file():
                h.update(str(f.relative_to(repo)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drives", type=int, default=16)
    ap.add_argument("--keep", type=Path)
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="fleetbench_", dir=a.keep))
    repo = tmp / "n2c"
    t0 = time.perf_counter()
    build(repo, a.drives)
    print(f"fleet bench: {a.drives} simulated KIA drives + 2 Udacity (tiny profile), simulated in "
          f"{time.perf_counter() - t0:.0f} s; the per-drive stages on each engine, {os.cpu_count()} CPUs")
    lock = (repo / "dvc.lock").read_bytes()  # simulate only: every per-drive stage is stale
    out, digests = {}, {}
    for engine, workers, label in RUNS:
        for sub in LAYERS:
            shutil.rmtree(repo / sub, ignore_errors=True)
        (repo / "dvc.lock").write_bytes(lock)
        wall, peak, err = timed_run(repo, engine, workers)
        ran = [ln for ln in err.splitlines() if ln.startswith("fleet:")]
        digests[label] = digest(repo)
        out[label] = {"wall_s": round(wall, 2), "peak_mib": round(peak / 2**20),
                      "summary": ran[-1] if ran else ""}
    base = out["dvc repro"]["wall_s"]
    same = len(set(digests.values())) == 1
    for label, r in out.items():
        print(f"  {label:16s} {r['wall_s']:7.1f} s  ({base / r['wall_s']:.2f}x dvc repro)  "
              f"peak {r['peak_mib']:6,d} MiB   {r['summary']}")
    print(f"  outputs identical across engines: {same} (sha256 of every file under {', '.join(LAYERS)})")
    if a.keep is None:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"runs": out, "identical": same}


if __name__ == "__main__":
    sys.exit(0 if main(sys.argv[1:])["identical"] else 1)
