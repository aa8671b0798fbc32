"""Adding a user's own dataset and drives to params.yaml: the library under `n2c dataset` and `n2c drive`.

A dataset is a `datasets.<name>` entry of params.yaml; a drive is a directory data/raw/<dataset>/<drive>/
tracked with `dvc add`. dataset_add and drive_add edit params.yaml in place (comments kept) and keep its
`dvc_foreach` lists in step (sync_foreach), so the next `dvc repro` runs the new dataset's or drive's stages.
The command line over them is pipeline/cli/dataset.py.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from pipeline.project.dataset_config import (
    DATASET_NAME_RE,
    DRIVE_NAME_RE,
    SOURCES,
    DatasetError,
    dataset_spec,
    dataset_specs,
    derive_foreach,
    suggest,
)
from pipeline.project.params_file import to_plain

FOREACH_COMMENT = (
    "GENERATED from `datasets` by n2c (dataset add / drive add / dataset sync): what dvc.yaml's foreach\n"
    "loops run over. Do not edit; every stage refuses to run when it is out of step with `datasets`."
)


def sync_foreach(doc: Any) -> bool:
    """Set doc["dvc_foreach"] to what doc["datasets"] declares (one flow mapping per item); True if it
    changed."""
    from ruamel.yaml.comments import CommentedMap

    from pipeline.project.params_file import flow

    want = derive_foreach(to_plain(doc))
    if to_plain(doc.get("dvc_foreach")) == want:
        return False
    block = CommentedMap()
    for group, items in want.items():
        if isinstance(items, list):  # dataset_names, vision_datasets: lists for dvc.yaml's matrix
            block[group] = flow(items)
            continue
        inner = CommentedMap()
        for key, item in items.items():
            inner[key] = flow(item)
        block[group] = inner if items else flow({})
    fresh = "dvc_foreach" not in doc
    doc["dvc_foreach"] = block
    if fresh:
        doc.yaml_set_comment_before_after_key("dvc_foreach", before=FOREACH_COMMENT, indent=0)
    return True


def load_params(params: Path):
    """params.yaml as a round-trip (comment-keeping) document; DatasetError when it is missing."""
    from pipeline.project.params_file import load_roundtrip

    if not params.exists():
        raise DatasetError(f"{params}: no such parameter file (run n2c from the repository root)")
    return load_roundtrip(params)


def dataset_add(params: Path, name: str, *, vehicle: str, source: str = "candump",
                test_drives: list[str] | None = None, vision: bool = False) -> dict:
    """Declare dataset `name` (its vehicle folder must pass `n2c vehicle check`); returns the new entry.

    `vision`: also train the image models on its camera frames (its drives need a front camera)."""
    from pipeline.project.params_file import flow, save_roundtrip
    from pipeline.project.vehicle_check import check_vehicle
    from pipeline.vehicle.signal_map import VehicleMapError, load_vehicle

    doc = load_params(params)
    datasets = doc.setdefault("datasets", {})
    if name in datasets:
        raise DatasetError(f"dataset {name!r} already exists in {params}")
    if not DATASET_NAME_RE.match(name):
        raise DatasetError(f"{name!r}: a dataset name is letters, digits and '_' (it names directories)")
    if source not in SOURCES:
        raise DatasetError(f"--source {source!r} is not a source kind{suggest(source, SOURCES)}")
    if not Path(vehicle).is_dir():
        raise DatasetError(f"--vehicle {vehicle}: not a vehicle folder (dbc/<vehicle>/ with vehicle.yaml "
                           "and its DBCs)")
    try:
        veh = load_vehicle(vehicle)
    except VehicleMapError as exc:
        raise DatasetError(str(exc).splitlines()[0] + f" (see `n2c vehicle check {vehicle}`)") from exc
    problems = check_vehicle(veh)
    if problems:
        raise DatasetError(f"{vehicle}: {problems[0]} ({len(problems)} problem(s): "
                           f"`n2c vehicle check {vehicle}`)")
    if (source == "udacity") != (veh.source == "udacity_csv"):
        raise DatasetError(f"--source {source} does not fit {vehicle}, whose map reads {veh.source} data")
    entry = {"vehicle": vehicle.rstrip("/"), "source": source, "drives": flow([]),
             "test_drives": flow(list(test_drives or ["test_*"])), "vision": bool(vision)}
    datasets[name] = entry
    dataset_specs(to_plain(doc))  # validate before writing
    sync_foreach(doc)
    save_roundtrip(doc, params)
    return entry


def _drive_name(path: Path, name: str | None) -> str:
    drive = name or (path.name if path.is_dir() else path.name.split(".")[0])
    if not DRIVE_NAME_RE.match(drive):
        raise DatasetError(f"{path}: {drive!r} is not a drive name (letters, digits, '_', '.', '-'); "
                           "give --name")
    return drive


def _check_drive_source(path: Path, spec) -> None:
    """The drive holds what its dataset's source kind reads, or a clear error before anything is copied."""
    if spec.kind == "udacity":  # an export, or the drive's ROS bags (udacity.rosbag_read.is_bag_drive)
        if not (path.is_dir() and ((path / "steering.csv").exists() or any(path.glob("*.bag")))):
            raise DatasetError(f"{path}: neither an udacity-driving-reader export (no steering.csv) nor a "
                               f"folder of ROS bags (no *.bag); dataset {spec.name} has source udacity")
        return
    if path.is_dir():
        if not (path / spec.log_name).is_file():
            found = sorted(p.name for p in path.iterdir() if p.name.startswith("can."))
            raise DatasetError(f"{path}/: no {spec.log_name} (dataset {spec.name} has source {spec.source}, "
                               f"so each drive holds {spec.log_name}; "
                               f"found {', '.join(found) or 'no can.* file'})")
    elif path.suffix != Path(spec.log_name).suffix:
        raise DatasetError(f"{path}: dataset {spec.name} reads {spec.source} logs ({spec.log_name}); "
                           f"this file is {path.suffix or 'without extension'}")


def _copy_in(src: Path, dst: Path, log_name: str | None, link: bool) -> None:
    """Copy (or hard-link) a drive into dst, atomically: a temp directory beside it, then one rename."""
    from pipeline.core.atomic import replace_dir_atomic

    def copy(a, b):  # hard links where asked and the file system allows, else a copy
        if link:
            try:
                return os.link(a, b)
            except OSError:
                pass
        return shutil.copy2(a, b)

    def build(tmp: Path) -> None:
        if src.is_dir():
            shutil.copytree(src, tmp, dirs_exist_ok=True, copy_function=copy)
        else:
            copy(src, tmp / log_name)

    replace_dir_atomic(dst, build)


def drive_add(params: Path, dataset: str, paths: list[Path], *, name: str | None = None, link: bool = False,
              dvc: bool = True, out=None) -> list[str]:
    """Bring drives into data/raw/<dataset>/<drive>/, `dvc add` each, list them in params.yaml; returns
    their names.

    Everything is checked before anything is written: a bad drive changes no file."""
    from pipeline.project.params_file import save_roundtrip

    doc = load_params(params)
    spec = dataset_spec(to_plain(doc), dataset)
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
            print(f"{dataset}/{drive}: {'linked' if link else 'copied'} {p} -> {dst}/",
                  file=out or sys.stderr)
        if dvc:
            from pipeline.scale.fleet import dvc_executable

            proc = subprocess.run([dvc_executable(), "add", "--quiet", *map(str, added)], capture_output=True,
                                  text=True)
            if proc.returncode != 0:
                last = (proc.stderr or proc.stdout).strip().splitlines()[-1:]
                raise DatasetError(f"dvc add failed: {last}")
    except BaseException:
        for dst in added:
            shutil.rmtree(dst, ignore_errors=True)
            Path(f"{dst}.dvc").unlink(missing_ok=True)
        raise
    from pipeline.project.params_file import flow

    entry = doc["datasets"][dataset]
    entry["drives"] = flow([*(entry.get("drives") or []), *(d for d, _ in plan)])  # one line, as written
    sync_foreach(doc)
    save_roundtrip(doc, params)
    return [d for d, _ in plan]
