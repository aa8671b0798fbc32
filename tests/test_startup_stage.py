"""Start-up hooks in real stage processes: stages/_params.py installs them before any stage imports cantools.

Every stage script is run as DVC runs it (`python stages/<x>.py ...`) under `-X importtime`, with
N2C_PARAMS naming no file, so it stops at its first read of params.yaml with everything it imports at
module level loaded. With the hook in place first, cantools comes without its tester, so neither
python-can nor asammdf (nor pandas and sympy, which asammdf pulls in) is imported; called late, or not
at all, `import cantools` imports all four. The data stages also start without polars, pyarrow, OpenCV,
scipy and matplotlib (imported where their work first uses them), so they start in numpy + yaml time.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STAGES = sorted(p for p in (ROOT / "stages").glob("*.py") if not p.name.startswith("_"))
KEPT_OUT = ("can", "asammdf", "pandas", "sympy", "cantools.tester")
# imported on first use (pipeline.core.startup.lazy_import, function-level imports), never at a stage start
LAZY_LIBS = ("polars", "pyarrow", "cv2", "scipy", "matplotlib")
DATA_STAGES = ("camera_frames", "decode", "drive_plots", "quality", "simulate", "timeline",
               "udacity_camera_frames", "udacity_timeline", "windows")
_IMPORTTIME = re.compile(r"^import time:\s+\d+ \|\s+\d+ \| ( *)(\S+)\s*$")


def _imported(stderr: str) -> set[str]:
    return {m.group(2) for line in stderr.splitlines() if (m := _IMPORTTIME.match(line))}


@pytest.mark.parametrize("script", STAGES, ids=[p.stem for p in STAGES])
def test_stage_process_starts_without_python_can_asammdf_pandas(script, tmp_path):
    absent = tmp_path / "absent-params.yaml"
    env = {**os.environ, "N2C_PARAMS": str(absent)}
    env.pop("N2C_TRACE_SOURCES", None)
    env.pop("N2C_DEBUG", None)
    run = subprocess.run([sys.executable, "-X", "importtime", str(script), "__no_dataset__", "__no_drive__"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300, check=False)
    errors = [line for line in run.stderr.splitlines() if not line.startswith("import time:")]
    # it stopped where it first read the parameters, after all its module-level imports
    assert run.returncode == 1 and any(f"n2c stage {script.stem}" in e and str(absent) in e
                                       for e in errors), errors
    imported = _imported(run.stderr)
    assert "pipeline.core.startup" in imported and "yaml" in imported
    assert not [m for m in KEPT_OUT if m in imported], (
        f"{script.name} imported {[m for m in KEPT_OUT if m in imported]}")
    if script.stem in DATA_STAGES:
        assert not [m for m in LAZY_LIBS if m in imported], (
            f"{script.name} imported {[m for m in LAZY_LIBS if m in imported]} at start")


def test_the_data_stages_exist():
    """DATA_STAGES names real stage scripts (a renamed stage must not drop out of the check above)."""
    assert set(DATA_STAGES) <= {p.stem for p in STAGES}


def test_a_stage_process_that_parses_a_dbc_still_loads_no_python_can(tmp_path):
    """A stage process (stages/_params.py first, as every stage starts) that then parses a DBC with cantools,
    as decode@ does on a DBC-cache miss: the hook keeps python-can, asammdf, pandas and sympy out."""
    code = ("import sys; sys.path.insert(0, 'stages'); import _params; "
            "from pipeline.vehicle.signal_map import load_vehicle; "
            "load_vehicle('dbc/kia_soul_ev').databases()")
    env = {**os.environ, "N2C_CACHE_DIR": ""}  # the cache off: cantools must parse the file
    run = subprocess.run([sys.executable, "-X", "importtime", "-c", code], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300, check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    imported = _imported(run.stderr)
    assert "cantools" in imported and "cantools.database" in imported
    assert not [m for m in KEPT_OUT if m in imported], [m for m in KEPT_OUT if m in imported]


def test_the_hook_is_called_once_in_params_and_by_no_stage():
    """One call, in stages/_params.py (which every stage imports first); none left in the stages."""
    calls = {}
    for path in sorted((ROOT / "stages").glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        calls[path.name] = sum(
            1 for node in ast.walk(tree)
            if isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", None))
            in {"hide_mf4_until_needed", "preload_can_without_mf4"}
        )
    assert calls.pop("_params.py") == 1
    assert not {k: v for k, v in calls.items() if v}
    for path in STAGES:  # and _params comes before any pipeline import of the stage
        body = ast.parse(path.read_text(encoding="utf-8")).body
        mods = [n.module for n in body if isinstance(n, ast.ImportFrom) and n.module]
        mods = [m for m in mods if m == "_params" or m.startswith("pipeline")]
        assert mods and mods[0] == "_params", f"{path.name}: {mods}"


def test_arrow_helpers_moved_out_of_startup():
    """pipeline.core.arrow_capsule holds the Arrow -> polars helpers; their old startup names resolve."""
    import pipeline.core.startup as startup
    from pipeline.core import arrow_capsule

    for name in ("arrow_from_numpy", "polars_from_arrow", "polars_from_arrow_table", "polars_from_numpy"):
        assert name not in vars(startup)
        assert getattr(startup, name) is getattr(arrow_capsule, name)
    with pytest.raises(AttributeError):
        startup.no_such_helper  # noqa: B018


def test_a_stage_outside_the_environment_says_what_to_run_in_one_line():
    """`python` without n2c's packages (here: -S, no site-packages) gets one line naming the fix, not a
    ModuleNotFoundError traceback from deep inside the stage."""
    out = subprocess.run([sys.executable, "-S", str(ROOT / "stages" / "quality.py")], capture_output=True,
                         text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 1
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "outside n2c's environment" in lines[0], out.stderr
    assert "make repro" in lines[0]
    assert "Traceback" not in out.stderr


def test_stages_pin_the_cpu_code_paths_of_numpy_torch_mkl_and_onednn():
    """Every stage imports stages/_params.py first, which pins the vector code paths (so the same commit
    gives the same bytes on another x86-64 CPU); a value the user set wins."""
    code = ("import sys; sys.path.insert(0, 'stages'); import _params, os; "
            "print([os.environ.get(k) for k in ('ATEN_CPU_CAPABILITY', 'MKL_CBWR', 'ONEDNN_MAX_CPU_ISA')])")
    env = {k: v for k, v in os.environ.items() if k not in ("ATEN_CPU_CAPABILITY", "MKL_CBWR")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True,
                         env={**env, "MKL_CBWR": "COMPATIBLE"})
    assert out.stdout.strip() == "['avx2', 'COMPATIBLE', 'AVX2']"
    probe = ("import sys; sys.path.insert(0, 'stages'); import _params, torch; "
             "print(torch.backends.cpu.get_cpu_capability())")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, check=True,
                         env=env)
    assert out.stdout.strip() == "AVX2"  # torch took the pinned path (where the CPU has AVX2 at all)
