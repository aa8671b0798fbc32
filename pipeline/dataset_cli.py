"""`n2c dataset add|list|sync` and `n2c drive add`: a user's own vehicle and drives in one command each.

A dataset is a `datasets.<name>` entry of params.yaml; a drive is a directory data/raw/<dataset>/<drive>/
tracked with `dvc add`. Both commands edit params.yaml in place (comments kept) and keep its
`dvc_foreach` lists in step, so the next `dvc repro` runs the new dataset's or drive's stages.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from pipeline.dataset_config import (
    DATASET_NAME_RE,
    DRIVE_NAME_RE,
    RAW_ROOT,
    SOURCES,
    DatasetError,
    dataset_spec,
    dataset_specs,
    derive_foreach,
    suggest,
)

FOREACH_COMMENT = (
    "GENERATED from `datasets` by n2c (dataset add / drive add / dataset sync): what dvc.yaml's foreach\n"
    "loops run over. Do not edit; every stage refuses to run when it is out of step with `datasets`."
)

EXAMPLES = {
    "dataset": """
        examples:
          n2c dataset add mycar --vehicle dbc/mycar              # a dataset of candump logs (can.log per drive)
          n2c dataset add rav4 --vehicle dbc/rav4 --source asc  # ... of Vector ASC logs (can.asc)
          n2c dataset list
          n2c dataset sync     # after editing `datasets` in params.yaml by hand
        """,
    "drive": """
        examples:
          n2c drive add mycar ~/drives/2026-05-01_a ~/drives/2026-05-02_b   # directories with can.log (+ video, gnss.csv)
          n2c drive add mycar ~/logs/candump-2026-05-03.log --name test_01    # a single log file
        """,
}


def _plain(doc: Any) -> Any:
    """A ruamel document as plain dicts and lists (what the stages see through yaml.safe_load)."""
    if isinstance(doc, dict):
        return {str(k): _plain(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_plain(v) for v in doc]
    return doc


def sync_foreach(doc: Any) -> bool:
    """Set doc["dvc_foreach"] to what doc["datasets"] declares (one flow mapping per item); True if it changed."""
    from ruamel.yaml.comments import CommentedMap

    from pipeline.params_file import flow

    want = derive_foreach(_plain(doc))
    if _plain(doc.get("dvc_foreach")) == want:
        return False
    block = CommentedMap()
    for group, items in want.items():
        inner = CommentedMap()
        for key, item in items.items():
            inner[key] = flow(item)
        block[group] = inner if items else flow({})
    fresh = "dvc_foreach" not in doc
    doc["dvc_foreach"] = block
    if fresh:
        doc.yaml_set_comment_before_after_key("dvc_foreach", before=FOREACH_COMMENT, indent=0)
    return True


def _load(params: Path):
    from pipeline.params_file import load_roundtrip

    if not params.exists():
        raise DatasetError(f"{params}: no such parameter file (run n2c from the repository root)")
    return load_roundtrip(params)


def _dvc() -> str:
    exe = Path(sys.executable).with_name("dvc")
    return str(exe) if exe.exists() else "dvc"


def dataset_add(params: Path, name: str, *, vehicle: str, source: str = "candump",
                test_drives: list[str] | None = None) -> dict:
    """Declare dataset `name` (its vehicle folder must pass `n2c vehicle check`); returns the new entry."""
    from pipeline.params_file import flow, save_roundtrip
    from pipeline.vehicles import VehicleMapError, check_vehicle, load_vehicle

    doc = _load(params)
    datasets = doc.setdefault("datasets", {})
    if name in datasets:
        raise DatasetError(f"dataset {name!r} already exists in {params}")
    if not DATASET_NAME_RE.match(name):
        raise DatasetError(f"{name!r}: a dataset name is letters, digits and '_' (it names directories)")
    if source not in SOURCES:
        raise DatasetError(f"--source {source!r} is not a source kind{suggest(source, SOURCES)}")
    if not Path(vehicle).is_dir():
        raise DatasetError(f"--vehicle {vehicle}: not a vehicle folder (dbc/<vehicle>/ with vehicle.yaml and its DBCs)")
    try:
        veh = load_vehicle(vehicle)
    except VehicleMapError as exc:
        raise DatasetError(str(exc).splitlines()[0] + f" (see `n2c vehicle check {vehicle}`)") from exc
    problems = check_vehicle(veh)
    if problems:
        raise DatasetError(f"{vehicle}: {problems[0]} ({len(problems)} problem(s): `n2c vehicle check {vehicle}`)")
    if (source == "udacity") != (veh.source == "udacity_csv"):
        raise DatasetError(f"--source {source} does not fit {vehicle}, whose map reads {veh.source} data")
    entry = {"vehicle": vehicle.rstrip("/"), "source": source, "drives": flow([]),
             "test_drives": flow(list(test_drives or ["test_*"]))}
    datasets[name] = entry
    dataset_specs(_plain(doc))  # validate before writing
    sync_foreach(doc)
    save_roundtrip(doc, params)
    return entry


def _drive_name(path: Path, name: str | None) -> str:
    drive = name or (path.name if path.is_dir() else path.name.split(".")[0])
    if not DRIVE_NAME_RE.match(drive):
        raise DatasetError(f"{path}: {drive!r} is not a drive name (letters, digits, '_', '.', '-'); give --name")
    return drive


def _check_drive_source(path: Path, spec) -> None:
    """The drive holds what its dataset's source kind reads, or a clear error before anything is copied."""
    if spec.kind == "udacity":
        if not (path.is_dir() and (path / "steering.csv").exists()):
            raise DatasetError(f"{path}: not an udacity-driving-reader export (no steering.csv); "
                               f"dataset {spec.name} has source udacity")
        return
    if path.is_dir():
        if not (path / spec.log_name).is_file():
            found = sorted(p.name for p in path.iterdir() if p.name.startswith("can."))
            raise DatasetError(f"{path}/: no {spec.log_name} (dataset {spec.name} has source {spec.source}, so each "
                               f"drive holds {spec.log_name}; found {', '.join(found) or 'no can.* file'})")
    elif path.suffix != Path(spec.log_name).suffix:
        raise DatasetError(f"{path}: dataset {spec.name} reads {spec.source} logs ({spec.log_name}); this file is "
                           f"{path.suffix or 'without extension'}")


def _copy_in(src: Path, dst: Path, log_name: str | None, link: bool) -> None:
    """Copy (or hard-link) a drive into dst, atomically: a temp directory beside it, then one rename."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent))
    copy = shutil.copy2
    if link:
        def copy(a, b):  # noqa: E306 - hard links where the file system allows, else a copy
            try:
                os.link(a, b)
            except OSError:
                shutil.copy2(a, b)
    try:
        if src.is_dir():
            shutil.copytree(src, tmp, dirs_exist_ok=True, copy_function=copy)
        else:
            copy(src, tmp / log_name)
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def drive_add(params: Path, dataset: str, paths: list[Path], *, name: str | None = None, link: bool = False,
              dvc: bool = True, out=None) -> list[str]:
    """Bring drives into data/raw/<dataset>/<drive>/, `dvc add` each, list them in params.yaml; returns their names.

    Everything is checked before anything is written: a bad drive changes no file."""
    from pipeline.params_file import save_roundtrip

    doc = _load(params)
    spec = dataset_spec(_plain(doc), dataset)
    if spec.simulated:
        raise DatasetError(f"dataset {dataset!r} is the simulator's (its drives are made in {spec.raw}/); "
                           f"make a dataset of your own: n2c dataset add NAME --vehicle {spec.vehicle}")
    if name and len(paths) != 1:
        raise DatasetError("--name names one drive: give a single PATH with it")
    plan = []
    for p in paths:
        if not p.exists():
            raise DatasetError(f"{p}: no such file or directory")
        drive = _drive_name(p, name)
        if drive in spec.drives or drive in [d for d, _ in plan]:
            raise DatasetError(f"dataset {dataset!r} already has a drive {drive!r}; give --name")
        dst = Path(spec.drive_dir(drive))
        if dst.exists():
            raise DatasetError(f"{dst}/ already exists; remove it or give --name")
        _check_drive_source(p, spec)
        plan.append((drive, p))
    added = []
    try:
        for drive, p in plan:
            dst = Path(spec.drive_dir(drive))
            _copy_in(p, dst, spec.log_name, link)
            added.append(dst)
            print(f"{dataset}/{drive}: {'linked' if link else 'copied'} {p} -> {dst}/", file=out or sys.stderr)
        if dvc:
            proc = subprocess.run([_dvc(), "add", "--quiet", *map(str, added)], capture_output=True, text=True)
            if proc.returncode != 0:
                raise DatasetError(f"dvc add failed: {(proc.stderr or proc.stdout).strip().splitlines()[-1:]}")
    except BaseException:
        for dst in added:
            shutil.rmtree(dst, ignore_errors=True)
            Path(f"{dst}.dvc").unlink(missing_ok=True)
        raise
    from pipeline.params_file import flow

    entry = doc["datasets"][dataset]
    entry["drives"] = flow([*(entry.get("drives") or []), *(d for d, _ in plan)])  # one line, as written
    sync_foreach(doc)
    save_roundtrip(doc, params)
    return [d for d, _ in plan]


# ---- command line ---------------------------------------------------------------------------------

def _cmd_dataset_add(args: argparse.Namespace) -> int:
    dataset_add(Path(args.params), args.name, vehicle=args.vehicle, source=args.source, test_drives=args.test_drives)
    print(f"{args.params}: dataset {args.name} added (vehicle {args.vehicle}, source {args.source}); "
          f"next: n2c drive add {args.name} PATH...")
    return 0


def _cmd_dataset_list(args: argparse.Namespace) -> int:
    import yaml

    specs = dataset_specs(yaml.safe_load(Path(args.params).read_text()))
    rows = [("dataset", "vehicle", "source", "drives", "raw")]
    rows += [(s.name, s.vehicle, s.source, str(len(s.drives)), s.raw + ("/  (simulated)" if s.simulated else "/"))
             for s in specs.values()]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r[:4], widths, strict=True)) + "  " + r[4])
    return 0


def _cmd_dataset_sync(args: argparse.Namespace) -> int:
    from pipeline.params_file import save_roundtrip

    doc = _load(Path(args.params))
    changed = sync_foreach(doc)
    if changed:
        save_roundtrip(doc, Path(args.params))
    print(f"{args.params}: dvc_foreach {'updated' if changed else 'already in step'} "
          f"({sum(len(v) for k, v in derive_foreach(_plain(doc)).items() if k != 'datasets')} drive(s))")
    return 0


def _cmd_drive_add(args: argparse.Namespace) -> int:
    names = drive_add(Path(args.params), args.dataset, [Path(p) for p in args.paths], name=args.name, link=args.link,
                      dvc=not args.no_dvc)
    tracked = " ".join(f"{RAW_ROOT}/{args.dataset}/{n}.dvc" for n in names)
    print(f"{args.params}: dataset {args.dataset} now lists {', '.join(names)}; next: "
          f"git add {args.params} {tracked} {RAW_ROOT}/{args.dataset}/.gitignore && dvc repro")
    return 0


def add_subparsers(sub, add) -> None:
    """The `dataset` and `drive` commands, on the top-level parser's subparsers (`add` makes a command)."""
    import textwrap

    fmt = argparse.RawDescriptionHelpFormatter
    p = add("dataset", "datasets in params.yaml: add one for a vehicle of yours, list them, resync the stage loops")
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    epilog = textwrap.dedent(EXAMPLES["dataset"])
    c = dsub.add_parser("add", help="declare a dataset (vehicle folder + source kind)", epilog=epilog,
                        formatter_class=fmt)
    c.add_argument("name", help="dataset name (letters, digits, _): data/<layer>/<name>/")
    c.add_argument("--vehicle", required=True, metavar="DIR", help="vehicle folder dbc/<vehicle>/ (vehicle.yaml + DBCs)")
    c.add_argument("--source", default="candump", choices=list(SOURCES), help="what each drive holds (default candump)")
    c.add_argument("--test-drives", nargs="+", default=None, metavar="PATTERN",
                   help="drive ids or patterns held out for testing (default test_*)")
    c.set_defaults(func=_cmd_dataset_add)
    c = dsub.add_parser("list", help="the datasets, their vehicle, source and drive count", epilog=epilog,
                        formatter_class=fmt)
    c.set_defaults(func=_cmd_dataset_list)
    c = dsub.add_parser("sync", help="rewrite params.yaml's dvc_foreach from its datasets", epilog=epilog,
                        formatter_class=fmt)
    c.set_defaults(func=_cmd_dataset_sync)
    for c in dsub.choices.values():
        c.add_argument("--params", default="params.yaml", help="parameter file (default params.yaml)")

    p = add("drive", "drives of a dataset: bring them into data/raw/<dataset>/, dvc add them, list them")
    dsub = p.add_subparsers(dest="drive_command", metavar="ACTION", required=True)
    c = dsub.add_parser("add", help="copy (or --link) drives in, `dvc add` them, list them in params.yaml",
                        epilog=textwrap.dedent(EXAMPLES["drive"]), formatter_class=fmt)
    c.add_argument("dataset", help="a dataset of params.yaml (n2c dataset list)")
    c.add_argument("paths", nargs="+", metavar="PATH", help="a drive directory (can.log, front.mp4, ...) or one log file")
    c.add_argument("--name", help="drive name (default: the directory name, or the file name without extension)")
    c.add_argument("--link", action="store_true", help="hard-link the files instead of copying (same file system)")
    c.add_argument("--no-dvc", action="store_true", help="do not run `dvc add` (track the drive yourself)")
    c.add_argument("--params", default="params.yaml", help="parameter file (default params.yaml)")
    c.set_defaults(func=_cmd_drive_add)
