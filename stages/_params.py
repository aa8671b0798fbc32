"""Shared by the stage scripts: read params.yaml (or the file in $N2C_PARAMS) and resolve repo paths."""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path

# A stage runs `python` from PATH (dvc.yaml): outside n2c's environment (`.venv/bin/dvc repro` without the
# venv activated) that is another interpreter, which lacks n2c and its dependencies. Say so in one line.
try:
    import yaml

    import pipeline  # noqa: F401 - the n2c library itself
except ModuleNotFoundError as _exc:
    sys.exit(f"n2c stage {Path(sys.argv[0]).stem}: {sys.executable} cannot import {_exc.name!r}: the stage "
             "runs outside n2c's environment. Run `make repro`, or `source .venv/bin/activate` "
             "then `dvc repro`.")

# Stages run from the repository root with repo-relative paths, so what they record (sources in reports and
# Parquet metadata) is the same on every machine.
os.chdir(Path(__file__).resolve().parents[1])

# numpy's AVX-512 kernels (exp, log, sin, ... and some reductions) round differently from its AVX2 and SSE
# ones in the last bit; the stages run without them so a drive simulated (and processed) on an AVX-512
# machine matches one made elsewhere. numpy reads this when it is first imported, which is after this module
# in every stage; AVX2 and SSE4.2 were checked to give byte-identical raw data. NPY_DISABLE_CPU_FEATURES
# set by the user wins.
os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512_SKX")
# The same for the models (torch reads these when its CPU kernels, MKL and oneDNN first run, after this):
# torch's own kernels on their AVX2 path, MKL's conditional numerical reproducibility on its AVX2 code path
# (one path on every x86-64 CPU with AVX2, Intel or AMD), oneDNN without AVX-512/AMX kernels. What each
# costs and changes: `python -m bench.determinism_bench`; the spread they close: docs/reproducibility.md.
os.environ.setdefault("ATEN_CPU_CAPABILITY", "avx2")
os.environ.setdefault("MKL_CBWR", "AVX2")
os.environ.setdefault("ONEDNN_MAX_CPU_ISA", "AVX2")

# Start-up hooks, once, before any stage imports cantools (pipeline.vehicle.signal_map does, at
# module level): python-can is then imported only if cantools.tester is used, asammdf (with pandas and
# sympy) only for an MF4 file, and the garbage collector is tuned for a batch process. Called after those
# imports, the hook could change nothing: ~1 s more of imports per stage process. It imports nothing heavy.
# tests/test_startup_stage.py checks it in real stage processes; `python -m bench.startup_bench` times them.
from pipeline.core.startup import hide_mf4_until_needed  # noqa: E402

hide_mf4_until_needed()

ROOT = Path(".")


@functools.cache
def params() -> dict:
    """The active parameter set (params.yaml, or $N2C_PARAMS), checked: its `dvc_foreach` lists must be
    what its `datasets` declare, or dvc.yaml would run a stale set of drives. Read once per stage process."""
    from pipeline.project.dataset_config import check_in_step

    path = Path(os.environ.get("N2C_PARAMS", "params.yaml"))
    with open(path, encoding="utf-8") as fh:
        p = yaml.safe_load(fh)
    check_in_step(p)
    return p


def dataset(name: str):
    """Dataset `name` of params.yaml (`project.dataset_config.DatasetSpec`); unknown -> one clear line."""
    from pipeline.project.dataset_config import dataset_spec

    return dataset_spec(params(), name)


def drive(dataset_name: str, drive_name: str):
    """The dataset of a drive that params.yaml lists under it (a drive it does not list is an error)."""
    from pipeline.project.dataset_config import DatasetError, suggest

    spec = dataset(dataset_name)
    if drive_name not in spec.drives:
        raise DatasetError(f"dataset {dataset_name!r} lists no drive {drive_name!r}"
                           f"{suggest(drive_name, spec.drives)}")
    where = Path(spec.drive_dir(drive_name))
    if not where.is_dir():
        hint = (f"{dataset_name}'s drives are made by the simulate stage "
                f"(params.yaml: simulate.{dataset_name}); "
                "put your own drives in a dataset of your own: n2c dataset add NAME --vehicle dbc/<vehicle>"
                if spec.simulated else f"add it with: n2c drive add {dataset_name} PATH")
        raise FileNotFoundError(f"{where}/: no such drive directory; {hint}")
    return spec


def declared(stage: str, **item: str) -> dict:
    """The part of the params that dvc.yaml declares for `stage` (its `params:` keys, `${item.x}` and
    `${key}` filled from `item`), nested as in params.yaml: what a stage passes on, so that a key the
    stage does not declare can neither change its output nor go unnoticed (a KeyError where it is read)."""
    import re

    with open("dvc.yaml", encoding="utf-8") as fh:
        st = yaml.safe_load(fh)["stages"][stage]
    keys = (st.get("do") or st).get("params") or []
    out: dict = {}
    for key in keys:
        key = re.sub(r"\$\{(?:item\.)?(\w+)\}", lambda m: item[m.group(1)], str(key))
        node, dst, parts = params(), out, key.split(".")
        for i, part in enumerate(parts):
            if not isinstance(node, dict) or part not in node:
                raise KeyError(f"dvc.yaml: stage {stage} declares param {key!r}, which params.yaml lacks")
            node = node[part]
            if i < len(parts) - 1:
                dst = dst.setdefault(part, {})
        dst[parts[-1]] = node
    return out


def _one_line_errors(exc_type, exc, tb) -> None:
    """Bad input (a missing file, a missing channel, an unreadable log) is one clear line, not a traceback.

    Set N2C_DEBUG=1 for the full traceback.
    """
    if issubclass(exc_type, (ValueError, FileNotFoundError, KeyError)) and not os.environ.get("N2C_DEBUG"):
        stage = Path(sys.argv[0]).stem
        print(f"n2c stage {stage} {' '.join(sys.argv[1:])}: error: {exc}", file=sys.stderr)
        return
    sys.__excepthook__(exc_type, exc, tb)


sys.excepthook = _one_line_errors


def _trace_sources() -> None:
    """With N2C_TRACE_SOURCES=<dir>, write at exit the repo's source files this process ran (its imported
    modules), so a test can check that dvc.yaml lists each of them as a dependency of the stage."""
    import atexit
    import json

    out = Path(os.environ["N2C_TRACE_SOURCES"]).resolve()
    repo = Path.cwd().resolve()

    def write() -> None:
        files = {str(Path(sys.argv[0]).resolve().relative_to(repo))}
        lib = sys.modules.get("pipeline")  # the n2c library may be installed from another checkout
        lib_root = Path(lib.__file__).resolve().parents[1] if lib is not None else repo
        for name, mod in list(sys.modules.items()):
            f = getattr(mod, "__file__", None)
            if not f or not os.path.isabs(f):  # torch._classes and torch._ops say "_classes.py"
                continue
            f = Path(f).resolve()
            root = lib_root if name == "pipeline" or name.startswith("pipeline.") else repo
            if f.is_relative_to(root):
                files.add(str(f.relative_to(root)))
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{Path(sys.argv[0]).stem}.{os.getpid()}.json").write_text(json.dumps(sorted(files)))

    atexit.register(write)


if os.environ.get("N2C_TRACE_SOURCES"):
    _trace_sources()
