"""Engines and `n2c fleet repro` on a small DVC repo of per-drive stages: every engine runs the same
commands, a failed drive (bad input, a killed worker) is reported and spoils no other drive, DVC records
each drive that succeeded, and a rerun redoes only what failed. The real stages under Ray are checked
byte for byte against `dvc repro` in tests/test_e2e_repro.py."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.scale import engine as eng
from pipeline.scale.fleet import dvc_executable, fleet_repro, plan

DECODE = """import sys, pathlib
raw = pathlib.Path('raw', sys.argv[1], 'can.log').read_text()
if 'BAD' in raw:
    sys.exit(f'raw/{sys.argv[1]}/can.log: line 1: not a candump line')
out = pathlib.Path('data/decoded', 'drive=' + sys.argv[1]); out.mkdir(parents=True, exist_ok=True)
(out / 'part.txt').write_text(raw.upper())
"""
TIMELINE = """import sys, pathlib
src = pathlib.Path('data/decoded', 'drive=' + sys.argv[1], 'part.txt').read_text()
out = pathlib.Path('data/timeline', 'drive=' + sys.argv[1]); out.mkdir(parents=True, exist_ok=True)
(out / 'part.txt').write_text(src[::-1])
"""


def _git(root: Path, *a: str) -> None:
    subprocess.run(["git", *a], cwd=root, check=True, capture_output=True)


@pytest.fixture
def fleet_repo(tmp_path) -> Path:
    """A git + DVC repo: drives d0..d3, decode@<d> -> timeline@<d>, a `summary` stage over all."""
    root = tmp_path / "repo"
    (root / "stages").mkdir(parents=True)
    (root / "stages/decode.py").write_text(DECODE)
    (root / "stages/timeline.py").write_text(TIMELINE)
    drives = [f"d{i}" for i in range(4)]
    for d in drives:
        (root / "raw" / d).mkdir(parents=True)
        (root / "raw" / d / "can.log").write_text(f"frames of {d}\n")
    (root / "params.yaml").write_text(yaml.safe_dump({"drives": {d: {"drive": d} for d in drives}}))
    py = "python"
    stages = {
        "decode": {"foreach": "${drives}", "do": {
            "cmd": f"{py} stages/decode.py ${{item.drive}}",
            "deps": ["stages/decode.py", "raw/${item.drive}"],
            "outs": ["data/decoded/drive=${item.drive}"]}},
        "timeline": {"foreach": "${drives}", "do": {
            "cmd": f"{py} stages/timeline.py ${{item.drive}}",
            "deps": ["stages/timeline.py", "data/decoded/drive=${item.drive}"],
            "outs": ["data/timeline/drive=${item.drive}"]}},
    }
    (root / "dvc.yaml").write_text(yaml.safe_dump({"stages": stages}, sort_keys=False))
    _git(root, "init", "-q")
    subprocess.run([dvc_executable(), "init", "-q"], cwd=root, check=True)
    return root


def _stale(root: Path) -> set[str]:
    out = subprocess.run([dvc_executable(), "status", "--json"], cwd=root, capture_output=True, text=True,
                         check=True).stdout
    import json

    return set(json.loads(out or "{}"))


def _fleet(root: Path, engine: str, workers: int, log=lambda m: None):
    return fleet_repro(root, engine=engine, workers=workers, stages=("decode", "timeline"), log=log)


def _tree(root: Path, sub: str) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted((root / sub).rglob("*")) if p.is_file()}


def test_plan_orders_the_per_drive_stages_by_dependency(fleet_repo):
    upstream, gens = plan(fleet_repo, ("decode", "timeline"))
    assert upstream == []
    assert gens == [[f"decode@d{i}" for i in range(4)], [f"timeline@d{i}" for i in range(4)]]


def test_fleet_output_equals_dvc_repro_and_dvc_records_it(fleet_repo, tmp_path, capfd):
    ref = tmp_path / "ref"
    subprocess.run(["cp", "-a", str(fleet_repo), str(ref)], check=True)
    subprocess.run([dvc_executable(), "repro", "-q"], cwd=ref, check=True)
    capfd.readouterr()
    run = _fleet(fleet_repo, "local", 2)
    said = capfd.readouterr()
    assert "lock file" not in said.out + said.err  # DVC's own chatter stays out of the fleet's log
    assert [r.ok for r in run.results] == [True] * 8 and not run.skipped
    for sub in ("data/decoded", "data/timeline"):
        assert _tree(fleet_repo, sub) == _tree(ref, sub)
    assert _stale(fleet_repo) == set()  # every instance recorded in dvc.lock as dvc repro records it
    lock = lambda r: yaml.safe_load((r / "dvc.lock").read_text())["stages"]  # noqa: E731
    assert lock(fleet_repo) == lock(ref)
    again = _fleet(fleet_repo, "local", 2)
    assert again.results == [] and again.up_to_date == 8


def test_a_bad_drive_fails_alone_and_a_rerun_redoes_only_it(fleet_repo):
    (fleet_repo / "raw/d2/can.log").write_text("BAD line\n")
    lines: list[str] = []
    run = _fleet(fleet_repo, "local", 2, log=lines.append)
    assert [r.name for r in run.failed] == ["decode@d2"]
    assert "raw/d2/can.log: line 1: not a candump line" in run.failed[0].error
    assert run.failed[0].returncode == 1
    assert run.skipped == ["timeline@d2"]
    assert any("decode@d2: FAILED" in m for m in lines)
    assert _stale(fleet_repo) == {"decode@d2", "timeline@d2"}  # the other six are recorded
    assert not (fleet_repo / "data/decoded/drive=d2").exists()  # no partial output
    (fleet_repo / "raw/d2/can.log").write_text("frames of d2\n")
    rerun = _fleet(fleet_repo, "local", 1)
    assert [r.name for r in rerun.results] == ["decode@d2", "timeline@d2"]
    assert all(r.ok for r in rerun.results) and _stale(fleet_repo) == set()


def test_engines_run_the_same_tasks_and_report_failures(tmp_path):
    tasks = [eng.Task(f"t{i}", (sys.executable, "-c", f"open('out{i}', 'w').write('{i}' * {i + 1})"),
                      str(tmp_path)) for i in range(3)]
    tasks.append(eng.Task("bad", (sys.executable, "-c", "import sys; sys.exit('no such signal: x')"),
                          str(tmp_path)))
    for workers in (1, 3):
        res = eng.run(tasks, engine="local", workers=workers)
        assert [r.name for r in res] == ["t0", "t1", "t2", "bad"]
        assert [r.ok for r in res] == [True, True, True, False]
        assert res[-1].returncode == 1 and res[-1].error == "no such signal: x"
        assert [(tmp_path / f"out{i}").read_text() for i in range(3)] == ["0", "11", "222"]


def test_engine_ray_without_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(RuntimeError, match=r"optional extra: pip install -e '\.\[ray\]'"):
        eng.run([eng.Task("t", ("true",))], engine="ray")


def test_an_unknown_engine_is_refused():
    with pytest.raises(ValueError, match="engine 'spark': expected one of local, ray"):
        eng.run([], engine="spark")


def test_a_killed_ray_worker_fails_its_task_only(tmp_path):
    """One Ray task whose worker is SIGKILLed: that task fails with no exit code, the other succeeds (the
    real stages on a 2-worker Ray cluster, byte for byte against dvc repro: tests/test_e2e_repro.py)."""
    pytest.importorskip("ray")
    killer = (sys.executable, "-c", "import os, signal; os.kill(os.getppid(), signal.SIGKILL)")
    tasks = [eng.Task("ok", (sys.executable, "-c", "print('fine')"), str(tmp_path)),
             eng.Task("killed", killer, str(tmp_path))]
    res = eng.run(tasks, engine="ray", workers=2)
    assert res[0].ok and res[0].where
    assert not res[1].ok and res[1].returncode is None and res[1].error  # the worker died: its task only
