"""The datasets a user declares in params.yaml, and the per-drive lists dvc.yaml's `foreach` loops run over.

A dataset is one entry under `datasets:` (vehicle folder, source kind, raw root, drives, test drives).
DVC cannot flatten "every drive of every dataset" itself, nor interpolate a list into `deps`, so the
loops read `dvc_foreach:`, which is derived from `datasets` here (`derive_foreach`), written by
`n2c dataset add|sync` and `n2c drive add`, and checked by every stage (`check_in_step`): it cannot
silently drift from what the user declared.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

RAW_ROOT = "data/raw"   # where a user's own drives live: data/raw/<dataset>/<drive>/ (tracked with `dvc add`)
SIM_ROOT = "data/sim"   # the simulate stage's output; no user data goes here

# source kind -> the log file every drive of such a dataset holds (CAN sources) or None (Udacity export)
SOURCES: dict[str, str | None] = {
    "candump": "can.log", "asc": "can.asc", "blf": "can.blf", "trc": "can.trc", "mf4": "can.mf4",
    "gvret": "can.csv", "mcap": "can.mcap", "udacity": None,
}
DATASET_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_]*$")
DRIVE_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class DatasetError(ValueError):
    """A dataset or drive declaration that cannot work, said in one line a user can act on."""


def suggest(word: str, candidates: Any) -> str:
    """`; did you mean 'kia'?` for a near miss, else the list of what exists."""
    names = sorted(str(c) for c in candidates)
    close = difflib.get_close_matches(word, names, n=1)
    if close:
        return f"; did you mean {close[0]!r}?"
    return f" (known: {', '.join(names) or 'none'})"


@dataclass(frozen=True)
class DatasetSpec:
    """One `datasets.<name>` entry of params.yaml, validated."""

    name: str
    vehicle: str                     # vehicle folder dbc/<vehicle>/ (signal map vehicle.yaml + its DBCs)
    source: str                      # a key of SOURCES
    raw: str                         # root of the drives: <raw>/<drive>/
    drives: tuple[str, ...]
    test_drives: tuple[str, ...]
    plots: bool = True
    vision: bool = True              # train the image models (vision, pilotnet) on its camera frames

    @property
    def kind(self) -> str:
        """`can` (decode -> timeline, camera video) or `udacity` (an udacity-driving-reader export)."""
        return "udacity" if self.source == "udacity" else "can"

    @property
    def log_name(self) -> str | None:
        return SOURCES[self.source]

    @property
    def simulated(self) -> bool:
        return self.raw == SIM_ROOT or self.raw.startswith(SIM_ROOT + "/")

    def drive_dir(self, drive: str) -> str:
        return f"{self.raw}/{drive}"


def parse_dataset(name: str, entry: Any) -> DatasetSpec:
    """Validate one `datasets.<name>` entry (raise DatasetError naming the key and what was expected)."""
    where = f"params.yaml: datasets.{name}"
    if not DATASET_NAME_RE.match(str(name)):
        raise DatasetError(f"{where}: a dataset name is letters, digits and '_' (it names directories), "
                           f"got {name!r}")
    if not isinstance(entry, Mapping):
        raise DatasetError(f"{where}: expected a mapping (vehicle, source, drives, test_drives), "
                           f"got {type(entry).__name__}")
    known = {"vehicle", "source", "raw", "drives", "test_drives", "plots", "vision"}
    unknown = sorted(set(entry) - known)
    if unknown:
        raise DatasetError(f"{where}: unknown key {unknown[0]!r}{suggest(unknown[0], known)}")
    if "vehicle" not in entry:
        raise DatasetError(f"{where}: no `vehicle` (the vehicle folder, e.g. dbc/kia_soul_ev)")
    source = str(entry.get("source", "candump"))
    if source not in SOURCES:
        raise DatasetError(f"{where}.source: {source!r} is not a source kind{suggest(source, SOURCES)}")
    drives = entry.get("drives") or []
    if not isinstance(drives, list):
        raise DatasetError(f"{where}.drives: expected a list of drive names, got {drives!r}")
    for d in drives:
        if not DRIVE_NAME_RE.match(str(d)):
            raise DatasetError(f"{where}.drives: {d!r} is not a drive name (letters, digits, '_', '.', '-')")
    dup = sorted({str(d) for d in drives if drives.count(d) > 1})
    if dup:
        raise DatasetError(f"{where}.drives: {dup[0]!r} is listed twice")
    test = entry.get("test_drives", ["test_*"])
    if not isinstance(test, list):
        raise DatasetError(f"{where}.test_drives: expected a list of drive names or patterns, got {test!r}")
    raw = str(entry.get("raw", f"{RAW_ROOT}/{name}")).rstrip("/")
    return DatasetSpec(name=str(name), vehicle=str(entry["vehicle"]).rstrip("/"), source=source, raw=raw,
                       drives=tuple(str(d) for d in drives), test_drives=tuple(str(t) for t in test),
                       plots=bool(entry.get("plots", True)), vision=bool(entry.get("vision", True)))


def dataset_specs(params: Mapping[str, Any]) -> dict[str, DatasetSpec]:
    """Every dataset declared in params (validated), in declaration order."""
    datasets = params.get("datasets") or {}
    if not isinstance(datasets, Mapping):
        raise DatasetError("params.yaml: `datasets` must be a mapping of dataset name -> entry")
    return {str(name): parse_dataset(str(name), entry) for name, entry in datasets.items()}


def dataset_spec(params: Mapping[str, Any], name: str) -> DatasetSpec:
    """The named dataset, or a DatasetError that lists the known ones (or the near miss)."""
    specs = dataset_specs(params)
    if name not in specs:
        raise DatasetError(f"unknown dataset {name!r}{suggest(name, specs)}")
    return specs[name]


def drive_key(dataset: str, drive: str) -> str:
    """The stage-instance name of a drive: decode@<dataset>-<drive>."""
    return f"{dataset}-{drive}"


def derive_foreach(params: Mapping[str, Any]) -> dict[str, Any]:
    """What dvc.yaml's loops run over, from `datasets`: datasets with drives, and their drives by kind;
    `dataset_names` and `vision_datasets` are lists, for the training stages' `matrix`;
    `closed_loop_datasets` are the datasets `closed_loop.datasets` names, with their vehicle folders (the
    closed-loop stage depends on the vehicle it simulates)."""
    out: dict[str, Any] = {"datasets": {}, "can_drives": {}, "udacity_drives": {}, "dataset_names": [],
                           "vision_datasets": [], "closed_loop_datasets": {}}
    for spec in dataset_specs(params).values():
        if not spec.drives:
            continue  # declared, no drive yet (`n2c drive add`): nothing to run
        out["datasets"][spec.name] = {"vehicle": spec.vehicle, "raw": spec.raw}
        out["dataset_names"].append(spec.name)
        if spec.vision:
            out["vision_datasets"].append(spec.name)
        for d in spec.drives:
            item = {"dataset": spec.name, "drive": d, "vehicle": spec.vehicle, "raw": spec.drive_dir(d)}
            out[f"{spec.kind}_drives"][drive_key(spec.name, d)] = item
    for name in (params.get("closed_loop") or {}).get("datasets") or []:
        if name in out["datasets"]:
            out["closed_loop_datasets"][name] = out["datasets"][name]
    return out


def check_in_step(params: Mapping[str, Any]) -> None:
    """Raise DatasetError if params.yaml's `dvc_foreach` is not what its `datasets` declare."""
    want = derive_foreach(params)
    have = params.get("dvc_foreach")
    if have == want:
        return
    have = have if isinstance(have, Mapping) else {}
    diffs = []
    for group, items in want.items():
        got = have.get(group) or {}
        diffs += [f"+{group}.{k}" for k in items if k not in got]
        diffs += [f"-{group}.{k}" for k in got if k not in items]
        if isinstance(items, Mapping) and isinstance(got, Mapping):
            diffs += [f"~{group}.{k}" for k in items if k in got and got[k] != items[k]]
    raise DatasetError("params.yaml: `dvc_foreach` is out of step with `datasets` "
                       f"({', '.join(diffs[:6]) or 'layout'}{' ...' if len(diffs) > 6 else ''}); "
                       "run `n2c dataset sync` (n2c dataset add / drive add keep it in step)")
