"""The incremental layer runner: one stage per layer and dataset that recomputes only the drives whose key
changed (issue 23), writing `<out_dir>/drive=<id>/...` (the query contract) and `<out_dir>/_manifest.json`.

A drive's key is sha256 over its parts: the stage's code and params (a `manifest.Recipe`, derived from the
stage's `dvc.yaml` entry), the vehicle folder's hash and the drive's input hash (DVC's own records where
they match the workspace, else hashed). What it guarantees:
- a stale drive (new, key changed, output missing) is computed into a temp folder beside its output and
  renamed into place (`core.atomic.replace_dir_atomic`): its previous output stays whole until then;
- each finished drive is journalled at once (`_manifest.journal`), so a killed run keeps what it finished
  and the rerun computes only the rest; the debris of killed computes is removed by the next run;
- the outputs of drives no longer listed are removed;
- the manifest is written last, atomically, deterministic (sorted, no host, time or engine);
- a drive that fails is not recorded (its previous output and entry stay), the others are, and the run
  raises `LayerFailed`, so the stage exits non-zero, DVC records nothing, and the rerun redoes that drive.
The stale drives run on an engine (`scale.engine.run_calls`: in this process, local processes or Ray),
chosen by the caller or by $N2C_LAYER_ENGINE, never by a stage's params; nothing starts when none is stale.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.core.atomic import remove_debris, replace_dir_atomic, write_text_atomic
from pipeline.scale import engine as eng
from pipeline.scale.manifest import (
    JOURNAL,
    MANIFEST,
    PARTS,
    DvcRecords,
    InputHash,
    Recipe,
    append_journal,
    drive_entry,
    input_hash,
    inputs_digest,
    manifest_text,
    read_manifest,
)

ENGINE_ENV = "N2C_LAYER_ENGINE"    # inprocess | local | ray; outside the stage's params by design
WORKERS_ENV = "N2C_LAYER_WORKERS"  # drives at a time on the local and ray engines
REASONS = ("new", *PARTS, "missing-output", "removed", "up-to-date")
_DRIVE_DIR = re.compile(r"drive=(.+)")
_DEBRIS = re.compile(r"\.(drive=.+)\.[a-z0-9_]{8}\.tmp")
Compute = Callable[[str, Path], None]


class LayerFailed(RuntimeError):
    """Some drives failed; the others were computed and recorded. `.run` says which."""

    def __init__(self, run: LayerRun) -> None:
        lines = [f"  {d}: {e.splitlines()[0] if e else 'failed'}" for d, e in sorted(run.failed.items())]
        super().__init__(f"{len(run.failed)} drive(s) failed ({len(run.computed)} computed and recorded):\n"
                         + "\n".join(lines))
        self.run = run


@dataclass
class LayerRun:
    """What a run did: drives computed, failed (-> error), removed, up to date, and where each drive's
    input hashes came from (DVC's records or hashing)."""

    computed: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    removed: list[str] = field(default_factory=list)
    up_to_date: list[str] = field(default_factory=list)
    inputs: dict[str, list[InputHash]] = field(default_factory=dict)


def drive_dir(out_dir: str | Path, drive: str) -> Path:
    """Where a drive's output lives: `<out_dir>/drive=<id>` (the query contract)."""
    if not drive or drive.startswith(".") or "/" in drive or os.sep in drive:
        raise ValueError(f"drive id {drive!r}: must be a plain name")
    return Path(out_dir) / f"drive={drive}"


def drive_entries(drives: Mapping[str, Sequence[str | Path]], recipe: Recipe, root: str | Path = "."
                  ) -> tuple[dict[str, dict[str, str]], dict[str, list[InputHash]]]:
    """Each listed drive's manifest entry as it would be now, and its inputs' hashes (with their source)."""
    records = DvcRecords(Path(root))
    parts = recipe.parts()
    entries, hashes = {}, {}
    for d in sorted(drives):
        paths = drives[d]
        if isinstance(paths, str | Path):
            raise TypeError(f"drive {d}: inputs must be a list of paths, not one path {paths!r}")
        hashes[d] = [input_hash(records, p) for p in paths]
        entries[d] = drive_entry(parts, inputs_digest(hashes[d]))
    return entries, hashes


def _reason(old: Mapping[str, str] | None, new: Mapping[str, str], out: Path) -> str:
    if old is None:
        return "new"
    for part in PARTS:
        if old.get(part) != new[part]:
            return part
    if old.get("key") != new["key"]:
        return "code"  # parts equal, key not: a key from another format; recompute
    return "up-to-date" if out.is_dir() else "missing-output"


def _listed_outputs(out_dir: Path) -> list[str]:
    """Drives with an output folder in `out_dir`."""
    if not out_dir.is_dir():
        return []
    return sorted(m.group(1) for n in os.listdir(out_dir)
                  if (m := _DRIVE_DIR.fullmatch(n)) and (out_dir / n).is_dir())


def _status(out_dir: Path, old: Mapping[str, Mapping[str, str]], new: Mapping[str, Mapping[str, str]]
            ) -> dict[str, str]:
    status = {d: _reason(old.get(d), new[d], drive_dir(out_dir, d)) for d in new}
    for d in set(old) | set(_listed_outputs(out_dir)):
        if d not in new:
            status[d] = "removed"
    return dict(sorted(status.items()))


def layer_status(out_dir: str | Path, drives: Mapping[str, Sequence[str | Path]], recipe: Recipe,
                 root: str | Path = ".") -> dict[str, str]:
    """drive -> why it is stale (new, code, params, vehicle, input, missing-output, removed) or up-to-date,
    against the layer's manifest (a layer without one: every listed drive is new)."""
    new, _ = drive_entries(drives, recipe, root)
    return _status(Path(out_dir), read_manifest(out_dir) or {}, new)


def build_drive(out_dir: str, drive: str, compute: Compute) -> None:
    """Compute one drive into a temp folder beside its output, then swap it in (the per-drive function
    every engine runs)."""
    replace_dir_atomic(drive_dir(out_dir, drive), lambda tmp: compute(drive, tmp))


def _fs_now(folder: Path) -> int:
    """The file system's clock now (ns), as debris mtimes are compared with."""
    fd, tmp = tempfile.mkstemp(prefix=".clock.", dir=folder)
    try:
        return os.fstat(fd).st_mtime_ns
    finally:
        os.close(fd)
        os.unlink(tmp)


def _sweep_debris(out_dir: Path, before_ns: int) -> None:
    """Remove what killed computes left in `out_dir` before this run began (temp folders, `.old` swaps)."""
    for name in os.listdir(out_dir):
        if m := _DEBRIS.fullmatch(name):
            remove_debris(out_dir / m.group(1), ".tmp", before_ns=before_ns)
        elif (name.startswith(".drive=") and name.endswith(".old")) or name.startswith(".clock."):
            entry = out_dir / name
            if entry.lstat().st_mtime_ns >= before_ns:
                continue
            if entry.is_dir():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)


def run_layer(out_dir: str | Path, drives: Mapping[str, Sequence[str | Path]], recipe: Recipe,
              compute: Compute, engine: str | None = None, *, root: str | Path = ".",
              workers: int | None = None, address: str | None = None,
              log: Callable[[str], None] | None = None) -> LayerRun:
    """Bring `<out_dir>/drive=<id>` up to date for every drive of `drives` (drive -> its input paths,
    relative to `root`): compute the stale ones with `compute(drive, tmp_dir)` on `engine` (default
    $N2C_LAYER_ENGINE, else inprocess), remove the unlisted ones, write the manifest; raises LayerFailed
    after recording the others when a drive fails."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    engine = engine or os.environ.get(ENGINE_ENV) or "inprocess"
    workers = workers or int(os.environ.get(WORKERS_ENV) or 1)
    say = log or (lambda _m: None)
    started = _fs_now(out_dir)
    old = read_manifest(out_dir) or {}
    new, hashes = drive_entries(drives, recipe, root)
    status = _status(out_dir, old, new)
    run = LayerRun(inputs=hashes)
    state = {d: e for d, e in old.items() if d in new}
    for d, why in status.items():
        if why == "removed":
            shutil.rmtree(drive_dir(out_dir, d), ignore_errors=True)
            run.removed.append(d)
        elif why == "up-to-date":
            run.up_to_date.append(d)
    stale = [d for d, why in status.items() if why not in ("removed", "up-to-date")]
    say(f"{out_dir}: {len(stale)} stale, {len(run.up_to_date)} up to date, {len(run.removed)} removed")

    def done(r: eng.Result) -> None:
        if r.ok:
            append_journal(out_dir, r.name, new[r.name])
            state[r.name] = new[r.name]
            run.computed.append(r.name)
        else:
            run.failed[r.name] = r.error
        say(f"  {r.name} ({status[r.name]}): {'ok' if r.ok else 'FAILED'} in {r.seconds:.1f} s")

    if stale:
        calls = [eng.Call(d, build_drive, (str(out_dir), d, compute)) for d in stale]
        eng.run_calls(calls, engine=engine, workers=workers, address=address, on_done=done)
    run.computed.sort()
    text, path = manifest_text(state), out_dir / MANIFEST
    if not path.is_file() or path.read_text(encoding="utf-8") != text:  # a no-op touches nothing
        write_text_atomic(text, path)
    (out_dir / JOURNAL).unlink(missing_ok=True)
    _sweep_debris(out_dir, started)
    if run.failed:
        raise LayerFailed(run)
    return run


# --- a layer from today's per-drive dvc.yaml entries (for `n2c fleet status`) ----------------------------

LAYER_STAGES = {"decoded": ("decode",), "timeline": ("timeline", "udacity_timeline"),
                "frames": ("camera_frames", "udacity_camera_frames")}  # data/<layer>/ <- these stages


def foreach_items(root: str | Path, stage: str, params_file: str = "params.yaml") -> list[dict]:
    """The items a dvc.yaml `foreach` stage loops over (a `${a.b}` of params.yaml, a list or a mapping)."""
    import yaml

    root = Path(root)
    entry = (yaml.safe_load((root / "dvc.yaml").read_text(encoding="utf-8")) or {})["stages"][stage]
    each = entry.get("foreach")
    if isinstance(each, str):
        m = re.fullmatch(r"\$\{([A-Za-z0-9_.]+)\}", each.strip())
        if not m:
            raise ValueError(f"dvc.yaml {stage}: foreach {each!r} is not a params reference")
        each = yaml.safe_load((root / params_file).read_text(encoding="utf-8")) or {}
        for part in m.group(1).split("."):
            each = each[part]
    items = list(each.values()) if isinstance(each, Mapping) else list(each or ())
    return [dict(i) for i in items]


def layer_inputs(root: str | Path, stage: str, dataset: str
                 ) -> tuple[Recipe, dict[str, list[str]]] | None:
    """A layer's recipe and drives (drive -> its data deps) for one dataset, from the stage's dvc.yaml
    entry and its foreach items; None when the stage has no item of that dataset."""
    from pipeline.scale.manifest import stage_recipe, stage_spec

    root = Path(root)
    items = [i for i in foreach_items(root, stage) if i.get("dataset") == dataset]
    if not items:
        return None
    specs = {i["drive"]: stage_spec(root / "dvc.yaml", stage, i) for i in items}
    return stage_recipe(root, next(iter(specs.values()))), {d: list(s.data) for d, s in specs.items()}
