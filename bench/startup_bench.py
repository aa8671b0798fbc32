"""Stage start-up: the seconds each DVC stage process spends importing before its first line of work.

Every stage script imports `stages/_params.py` first, which installs n2c's start-up hooks
(`pipeline.core.startup.hide_mf4_until_needed`): cantools then comes without python-can, and python-can
without asammdf (and with it pandas and sympy). Target (issue 13): under half a second per stage.

Each stage runs as itself (`runpy` as `__main__`, its folder first on sys.path, as `python stages/<x>.py`)
in a fresh interpreter with `N2C_PARAMS` naming no file, so it stops at its first read of params.yaml:
everything it imported at module level is loaded, nothing is read or written. The best of `--repeat`
runs is reported, with any of python-can, asammdf, pandas, sympy that got loaded anyway.

Beside it, the floor: the best of `--repeat` fresh interpreters that import only the third-party
libraries of LIBS the stage had loaded by then (numpy and yaml, for every stage today), i.e. what the
stage cannot start faster than. polars, pyarrow, OpenCV, scipy and matplotlib are imported where a stage
first uses them (`pipeline.core.startup.lazy_import`, function-level imports), so they are not in start-up:
a stage that uses them pays for them later, in its work.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ROOT / "stages"
TARGET_S = 0.5
HEAVY = ("can", "asammdf", "pandas", "sympy")  # what the start-up hooks keep out of a stage process
# third-party libraries whose import a stage may need at start: the floor is the import of those it loaded
LIBS = ("numpy", "yaml", "pyarrow", "polars", "cv2", "scipy", "matplotlib", "cantools")

_CHILD = r"""
import json, os, runpy, sys, time
stage = sys.argv[1]
sys.argv = [stage, "__startup_bench__", "__startup_bench__"]
sys.path.insert(0, os.path.dirname(stage))
t0 = time.perf_counter()
error = None
try:
    runpy.run_path(stage, run_name="__main__")
except FileNotFoundError as exc:  # its first read of params.yaml: N2C_PARAMS names no file
    if os.environ["N2C_PARAMS"] not in str(exc):
        error = repr(exc)
except BaseException as exc:
    error = repr(exc)
else:
    error = "the stage ran without reading N2C_PARAMS"
dt = time.perf_counter() - t0
print(json.dumps({"imports_s": dt, "error": error, "heavy": [m for m in HEAVY if m in sys.modules],
                  "libs": [m for m in LIBS if m in sys.modules], "modules": len(sys.modules)}))
"""

_FLOOR = r"""
import sys, time
t0 = time.perf_counter()
for name in sys.argv[1:]:
    __import__(name)
print(time.perf_counter() - t0)
"""


def stage_scripts() -> list[Path]:
    """Every stage script (stages/*.py but the shared _params.py), by name."""
    return sorted(p for p in STAGES.glob("*.py") if not p.name.startswith("_"))


def stage_startup(script: Path, *, python: str = sys.executable) -> dict:
    """One fresh stage process up to its first params read: {imports_s, error, heavy, modules}."""
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "N2C_PARAMS": str(Path(tmp) / "absent-params.yaml")}
        env.pop("N2C_TRACE_SOURCES", None)
        code = f"HEAVY = {HEAVY!r}\nLIBS = {LIBS!r}\n{_CHILD}"
        run = subprocess.run([python, "-c", code, str(script)], capture_output=True, text=True, env=env,
                             cwd=ROOT, check=False)
    if run.returncode != 0 or not run.stdout.strip():
        raise RuntimeError(f"{script.name}: start-up probe failed (rc {run.returncode}):\n"
                           f"{run.stderr[-2000:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def import_floor(libs: list[str], *, repeat: int = 3, python: str = sys.executable) -> float:
    """Best of `repeat` fresh interpreters importing just `libs` (in this order): seconds.

    Run with the environment a stage sets up first (stages/_params.py's NPY_DISABLE_CPU_FEATURES)."""
    env = {**os.environ}
    env.setdefault("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512_SKX")
    best = float("inf")
    for _ in range(max(1, repeat)):
        run = subprocess.run([python, "-c", _FLOOR, *libs], capture_output=True, text=True, env=env, cwd=ROOT,
                             check=True)
        best = min(best, float(run.stdout.strip().splitlines()[-1]))
    return best


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="processes per stage; the fastest counts")
    ap.add_argument("stages", nargs="*", help="stage names (default: every stages/*.py)")
    args = ap.parse_args(argv)
    scripts = [STAGES / f"{s}.py" for s in args.stages] if args.stages else stage_scripts()
    print("stage start-up: imports before the first line of work "
          f"(best of {args.repeat}; target < {TARGET_S} s); floor: the same process importing only the "
          "libraries it loaded")
    out: dict[str, dict] = {}
    floors: dict[tuple[str, ...], float] = {}
    for script in scripts:
        runs = [stage_startup(script) for _ in range(max(1, args.repeat))]
        best = min(runs, key=lambda r: r["imports_s"])
        libs = tuple(best["libs"])
        if libs not in floors:
            floors[libs] = import_floor(list(libs), repeat=args.repeat)
        out[script.stem] = {"imports_s": round(best["imports_s"], 4), "floor_s": round(floors[libs], 4),
                            "libs": list(libs), "modules": best["modules"], "heavy_modules": best["heavy"],
                            "error": best["error"]}
        flag = "ok" if best["imports_s"] < TARGET_S and not best["heavy"] and not best["error"] else "SLOW"
        extra = f"  loaded: {', '.join(best['heavy'])}" if best["heavy"] else ""
        extra += f"  error: {best['error']}" if best["error"] else ""
        print(f"  {script.stem:21s} {best['imports_s']:6.3f} s  floor {floors[libs]:6.3f} s "
              f"({', '.join(libs) or 'none'})  {best['modules']:5d} modules  {flag}{extra}")
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
