"""Adding a user's own dataset and drives to params.yaml: the library under `n2c dataset` and `n2c drive`.

A dataset is a `datasets.<name>` entry of params.yaml; a drive is a directory data/raw/<dataset>/<drive>/
tracked with `dvc add`. dataset_add and drive_add edit params.yaml in place (comments kept) and keep its
`dvc_foreach` lists in step (sync_foreach), so the next `dvc repro` runs the new dataset's or drive's stages.
The command line over them is pipeline/cli/dataset.py.
"""

from __future__ import annotations

import os
import re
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
    DatasetSpec,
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


def _check_drive_source(path: Path, spec: DatasetSpec) -> None:
    """The drive holds what its dataset's source kind reads, or a clear error before anything is copied:
    the files it needs are there (by name) and are in a format n2c reads (their first bytes, read here)."""
    if spec.kind == "udacity":  # an export, or the drive's ROS bags (udacity.rosbag_read.is_bag_drive)
        if not (path.is_dir() and ((path / "steering.csv").exists() or any(path.glob("*.bag")))):
            raise DatasetError(f"{path}: neither an udacity-driving-reader export (no steering.csv) nor a "
                               f"folder of ROS bags (no *.bag); dataset {spec.name} has source udacity")
        if (path / "steering.csv").exists():
            _check_export(path, spec)
        else:
            for bag in sorted(path.glob("*.bag")):
                _check_bag(bag, spec)
        return
    if path.is_dir():
        if not (path / spec.log_name).is_file():
            found = sorted(p.name for p in path.iterdir() if p.name.startswith("can."))
            raise DatasetError(f"{path}/: no {spec.log_name} (dataset {spec.name} has source {spec.source}, "
                               f"so each drive holds {spec.log_name}; "
                               f"found {', '.join(found) or 'no can.* file'})")
        _check_can_log(path / spec.log_name, spec)
    elif path.suffix != Path(spec.log_name).suffix:
        raise DatasetError(f"{path}: dataset {spec.name} reads {spec.source} logs ({spec.log_name}); "
                           f"this file is {path.suffix or 'without extension'}")
    else:
        _check_can_log(path, spec)


# How much of each file drive_add reads to tell that n2c can read it: enough for a few thousand frames or
# rows, little enough that adding a drive with a multi-GB log stays as fast as the copy.
HEAD_BYTES = 256 * 1024
_WHOLE_ONLY = {"mf4": b"MDF "}  # formats readable only whole: a bigger file's signature is checked instead


def _check_can_log(log: Path, spec: DatasetSpec) -> None:
    """`log` is a CAN log the decode stage can read: its format is told as the stage tells it
    (read.detect_format, by extension and content) and its first HEAD_BYTES parse with that format's reader,
    or DatasetError naming the file and why. (A log is large: the rest is the stage's to read.)"""
    from pipeline.frames.common import read_head
    from pipeline.frames.read import detect_format
    from pipeline.frames.schema import FrameReadError

    label = str(log)
    where = f"dataset {spec.name} has source {spec.source}"
    try:
        if log.stat().st_size == 0:
            raise DatasetError(f"{log}: empty file, not a CAN log ({where})")
        fmt = detect_format(log)
        head = read_head(log, HEAD_BYTES + 1, name=label)
        whole = len(head) <= HEAD_BYTES  # read to the end (after gunzipping, where compressed)
        if fmt in _WHOLE_ONLY and not whole:
            if not head.startswith(_WHOLE_ONLY[fmt]):
                raise FrameReadError(f"{label}: not an {fmt.upper()} file (it does not start with "
                                     f"{_WHOLE_ONLY[fmt].decode()!r})")
            return
        head = head[:HEAD_BYTES]
        if not whole and fmt not in ("blf", "mcap"):  # text: whole lines only (binary readers stop at a cut)
            head = head[: head.rfind(b"\n") + 1] or head
        _read_frames_of(fmt, head, label)
    except FrameReadError as exc:
        why = str(exc).strip().splitlines()[0].removeprefix(f"{label}: ")
        why = why.split(". Accepted formats:")[0]  # detect_format's list and --format hint: not for a drive
        raise DatasetError(f"{log}: unreadable CAN log: {_printable(why)} ({where})") from None
    except OSError as exc:
        raise DatasetError(f"{log}: cannot read ({exc.strerror or exc})") from None


def _printable(text: str, limit: int = 300) -> str:
    """One line of a reader's message for the terminal: control characters escaped, and the middle of a
    long one (a quoted line of binary junk) cut out, keeping how it starts and what it says at the end."""
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text.strip().splitlines()[0])
    return text if len(text) <= limit else f"{text[: limit // 3]} ... {text[-(2 * limit) // 3:]}"


def _read_frames_of(fmt: str, data: bytes, label: str) -> None:
    """Parse `data` (a log's first bytes) with the reader read.read_frames would use for `fmt`, with the
    decode stage's options (UTC, no candump console period); raises FrameReadError where it cannot."""
    from pipeline.frames.schema import FrameReadError

    try:
        if fmt == "candump":
            from pipeline.frames.candump import read_candump_log

            read_candump_log(data, name=label)
        elif fmt == "candump-console":
            from pipeline.frames.candump_console import read_candump_console

            read_candump_console(data, name=label)
        elif fmt in ("asc", "blf", "trc", "mf4"):
            from pipeline.frames import pycan_formats

            pycan_formats.READERS[fmt](data, name=label)
        elif fmt == "gvret":
            from pipeline.frames.gvret import read_gvret

            read_gvret(data, name=label)
        else:
            from pipeline.frames.mcap_frames import read_mcap_frames

            read_mcap_frames(data, name=label)
    except FrameReadError:
        raise
    except Exception as exc:  # noqa: BLE001 - a reader's own failure on foreign bytes is still "unreadable"
        raise FrameReadError(f"{label}: unreadable as {fmt} ({type(exc).__name__}: {exc})") from None


def _check_export(path: Path, spec: DatasetSpec) -> None:
    """An udacity-driving-reader export the udacity stages can read: the importer's own read of the folder
    for the dataset's vehicle map (bagdump.read_udacity_drive) over the first HEAD_BYTES of each CSV (so
    a required file is there, headers have the mapped columns, some rows parse), or a DatasetError."""
    from pipeline.udacity.bagdump import read_udacity_drive
    from pipeline.udacity.export import UdacityFormatError
    from pipeline.vehicle.signal_map import VehicleMapError, load_vehicle

    where = f"dataset {spec.name} has source udacity"
    try:
        vehicle = load_vehicle(spec.vehicle)
    except VehicleMapError as exc:
        raise DatasetError(f"{str(exc).splitlines()[0]} (see `n2c vehicle check {spec.vehicle}`)") from None
    texts: dict[str, str] = {}
    for csv in sorted(path.glob("*.csv")):
        try:
            with open(csv, "rb") as fh:
                head = fh.read(HEAD_BYTES + 1)
        except OSError as exc:
            raise DatasetError(f"{csv}: cannot read ({exc.strerror or exc})") from None
        if len(head) > HEAD_BYTES:  # whole lines only
            head = head[: head.rfind(b"\n") + 1] or head[:HEAD_BYTES]
        try:
            head.split(b"\n", 1)[0].decode("utf-8")
            binary = b"\0" in head
        except UnicodeDecodeError:
            binary = True
        if binary:
            raise DatasetError(f"{csv}: binary data, not a CSV of an udacity-driving-reader export ({where})")
        texts[csv.name] = head.decode("utf-8", errors="replace")
    try:
        drive = read_udacity_drive(path, vehicle, texts=texts)
    except UdacityFormatError as exc:
        raise DatasetError(f"{_printable(str(exc))} ({where})") from None
    for name, report in drive.files.items():
        if report.rows and not report.rows_used:
            raise DatasetError(f"{path / name}: none of its first {report.rows} data rows parse (line "
                               f"{report.bad_lines[0]} is the first; header {','.join(report.columns)}: "
                               f"expected an integer ns timestamp and numbers; {where})")


def _check_bag(bag: Path, spec: DatasetSpec) -> None:
    """A ROS 1 bag the udacity stages can open: magic, bag header record, an index inside the file (the
    header only: the index itself is at the end), or DatasetError naming the bag and why."""
    from rosbags.rosbag1.reader import Header, ReaderError, RecordType

    where = f"dataset {spec.name} has source udacity"
    try:
        with open(bag, "rb") as fh:
            magic = fh.readline(64)
            if not re.fullmatch(rb"#ROSBAG V(\d+)\.(\d+)\n", magic):
                raise DatasetError(f"{bag}: not a ROS bag (it does not start with '#ROSBAG V2.0'; {where})")
            if magic != b"#ROSBAG V2.0\n":
                raise DatasetError(f"{bag}: a {magic.decode().strip()[1:]} bag; n2c reads ROS 1 bags "
                                   f"(V2.0) ({where})")
            index_pos = Header.read(fh, RecordType.BAGHEADER).get_uint64("index_pos")
            size = os.fstat(fh.fileno()).st_size
    except ReaderError as exc:
        raise DatasetError(f"{bag}: not a readable ROS 1 bag ({exc}; {where})") from None
    except OSError as exc:
        raise DatasetError(f"{bag}: cannot read ({exc.strerror or exc})") from None
    if index_pos == 0:
        raise DatasetError(f"{bag}: the bag has no index (recording not closed cleanly?); run "
                           f"`rosbag reindex` on it ({where})")
    if index_pos > size:
        raise DatasetError(f"{bag}: cut short (its index is at byte {index_pos}, the file has {size}; "
                           f"{where})")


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

    Everything is checked before anything is written: a bad drive changes no file. That includes each
    log's content (the first bytes, read as the stages will read them): a file n2c cannot read is refused
    here, in one line naming it, not at `dvc repro`."""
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
