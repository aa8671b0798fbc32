"""End to end: `dvc repro` on the tiny profile in a temporary copy of the repository.

A broken dvc.yaml, a stage that cannot find its inputs or a params key a stage does not know fails
here, before it can land.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest
import yaml

from pipeline.profiles import merge_params

ROOT = Path(__file__).resolve().parents[1]


def _repo_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                         capture_output=True, check=True).stdout.decode()
    return [f for f in out.split("\0") if f and (ROOT / f).is_file()]


@pytest.fixture(scope="module")
def repo(tmp_path_factory) -> Path:
    dst = tmp_path_factory.mktemp("e2e") / "n2c"
    for f in _repo_files():
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst / f)
    (dst / "dvc.lock").unlink(missing_ok=True)
    params = merge_params(yaml.safe_load((dst / "params.yaml").read_text()),
                          yaml.safe_load((dst / "profiles/tiny.yaml").read_text()))
    (dst / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "N2C_TRACE_SOURCES": str(dst.parent / "sources")}  # stages/_params.py: the code each stage ran
    subprocess.run(["git", "init", "-q"], cwd=dst, check=True)
    proc = subprocess.run([str(Path(sys.executable).parent / "dvc"), "repro"], cwd=dst, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"dvc repro failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return dst


def test_repro_builds_every_dataset_artifact(repo):
    drives = yaml.safe_load((repo / "params.yaml").read_text())["datasets"]["kia"]["drives"]
    for d in drives:
        assert (repo / f"data/raw/kia/{d}/can.log").stat().st_size > 0
        assert any((repo / f"data/decoded/kia/drive={d}").glob("*.parquet"))
        assert (repo / f"data/timeline/kia/drive={d}/part.parquet").exists()
        assert any((repo / f"data/frames/kia/drive={d}").glob("frames-*.npy"))
    udacity = yaml.safe_load((repo / "params.yaml").read_text())["datasets"]["udacity"]["drives"]
    for d in udacity:
        assert (repo / f"data/raw/udacity/{d}/steering.csv").exists()
        assert (repo / f"data/timeline/udacity/drive={d}/part.parquet").exists()
        assert any((repo / f"data/frames/udacity/drive={d}").glob("frames-*.npy"))
    for ds in ("kia", "udacity"):
        w = repo / "data/windows" / ds
        train, test = pl.read_parquet(w / "train.parquet"), pl.read_parquet(w / "test.parquet")
        assert train.height > 0 and test.height > 0
        assert set(train["drive"]).isdisjoint(set(test["drive"]))
        assert json.loads((w / "norm.json").read_text())["fitted_on"]["split"] == "train"
    summary = json.loads((repo / "reports/quality/summary.json").read_text())
    assert set(summary["drives"]) == {f"kia/{d}" for d in drives} | {f"udacity/{d}" for d in udacity}


def test_timeline_is_queryable_across_drives(repo):
    lf = pl.scan_parquet(str(repo / "data/timeline/kia/**/*.parquet"), hive_partitioning=True)
    per = lf.group_by("drive").agg(pl.len()).collect()
    assert per.height == 3


def test_repro_again_is_a_no_op(repo):
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.run([str(Path(sys.executable).parent / "dvc"), "status"], cwd=repo, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "changed" not in proc.stdout, proc.stdout


def test_every_stage_declares_the_source_it_ran(repo):
    """dvc.yaml lists, for every stage, each repo source file the stage's processes imported (their render
    workers included): a change to an undeclared module would otherwise leave stale outputs in place."""
    stages = yaml.safe_load((repo / "dvc.yaml").read_text())["stages"]
    by_script = {}
    for name, st in stages.items():
        body = st.get("do", st)
        by_script[Path(body["cmd"].split()[1]).stem] = (name, [d for d in body["deps"] if "${" not in d])
    ran: dict[str, set[str]] = {}
    for f in (repo.parent / "sources").glob("*.json"):
        ran.setdefault(f.name.split(".")[0], set()).update(json.loads(f.read_text()))
    assert set(ran) == set(by_script), "every stage script should have run and left its trace"
    undeclared = {}
    for script, files in sorted(ran.items()):
        name, deps = by_script[script]
        missing = sorted(f for f in files if not any(f == d or f.startswith(d.rstrip("/") + "/") for d in deps))
        if missing:
            undeclared[name] = missing
    assert not undeclared, f"stages ran source files dvc.yaml does not list as their deps: {undeclared}"
