"""`n2c fleet repro`: the per-drive DVC stages (decode, timeline, camera frames, ...) that DVC finds out of
date, run in parallel on an engine (`scale.engine`: local processes or Ray), each recorded in dvc.lock
as `dvc repro` would record it, then `dvc repro` for the rest of the graph.

DVC stays the source of truth: it says which stage instances are stale (`Stage.changed`), the engine runs
exactly their commands, and each one that succeeded is recorded as `dvc commit` would; a failed drive is
reported and left stale (its downstream skipped), so a rerun redoes only what failed. Upstream stages that
are not per drive (e.g. `simulate`) are reproduced first by DVC itself.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.scale import engine as eng

PER_DRIVE_STAGES = ("decode", "timeline", "camera_frames", "udacity_timeline", "udacity_camera_frames")


@dataclass
class FleetRun:
    """What a fleet run did: results per stage instance, those skipped because an upstream drive failed."""

    results: list[eng.Result] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    up_to_date: int = 0

    @property
    def failed(self) -> list[eng.Result]:
        return [r for r in self.results if not r.ok]


def _template(stage_name: str) -> str:
    return stage_name.split("@", 1)[0]


@contextlib.contextmanager
def _params_parsed_once():
    """Parse each params file once while many stages are checked or recorded. DVC re-reads params.yaml
    for every params dependency of every stage (three times a stage when recording), and the file grows
    with the drive list: quadratic, 0.1 s a read at 100 drives. Only local files, keyed by mtime and size."""
    try:
        from dvc.dependency import param as dvc_param

        original = dvc_param.load_path
    except (ImportError, AttributeError):  # another DVC layout: no shortcut, same results
        yield
        return
    cache: dict = {}

    def load_path(path, fs, **kwargs):
        if type(fs).__name__ != "LocalFileSystem":
            return original(path, fs, **kwargs)
        try:
            st = os.stat(path)
        except OSError:
            return original(path, fs, **kwargs)
        key = (str(path), st.st_mtime_ns, st.st_size, tuple(sorted(kwargs.items())))
        if key not in cache:
            cache[key] = original(path, fs, **kwargs)
        return copy.deepcopy(cache[key])

    dvc_param.load_path = load_path
    try:
        yield
    finally:
        dvc_param.load_path = original


@contextlib.contextmanager
def _repo(root: Path):
    """DVC's Repo at `root`, with the working directory there (DVC resolves stage paths from the cwd)."""
    from dvc.repo import Repo

    with contextlib.chdir(root), Repo(str(root)) as repo, _params_parsed_once():
        yield repo


def _layout(root: Path, stages: Sequence[str]) -> tuple[list[str], list[list[str]], dict[str, set[str]]]:
    """(upstream stages that are not per drive, per-drive stage names in dependency generations, and for
    each per-drive stage the per-drive stages it depends on, directly or not), from one index load."""
    import networkx as nx

    with _repo(root) as repo:
        g = repo.index.graph  # edges: stage -> the stages it depends on
        per = [s for s in g if _template(s.name) in stages]
        per_set = set(per)
        upstream = sorted({u.name for s in per for u in nx.descendants(g, s) if u not in per_set})
        gens = [sorted(s.name for s in gen)
                for gen in nx.topological_generations(g.subgraph(per).reverse(copy=True))]
        needs = {s.name: {u.name for u in nx.descendants(g, s) if u in per_set} for s in per}
        return upstream, gens, needs


def plan(root: str | Path, stages: Sequence[str] = PER_DRIVE_STAGES) -> tuple[list[str], list[list[str]]]:
    """(upstream stages that are not per drive, per-drive stage names in dependency generations)."""
    upstream, gens, _ = _layout(Path(root), stages)
    return upstream, gens


def _stale(root: Path, names: Sequence[str]) -> list[tuple[str, str, list[str]]]:
    """(name, cmd, out paths) of the named stages DVC finds changed."""
    with _repo(root) as repo, repo.lock:  # Stage.changed reads dvc.lock and hashes under the repo lock
        by = {s.name: s for s in repo.index.graph}
        return [(n, by[n].cmd, [str(o.fs_path) for o in by[n].outs]) for n in names if by[n].changed()]


def record_stages(root: Path, names: Sequence[str]) -> None:
    """Record each stage in dvc.lock and cache its outputs, as `dvc repro` does after running it: what
    `dvc commit --force` does per stage, with the index loaded and dvc.lock written once for all of them
    (per-stage `Repo.commit` calls reload both: ~2 s a stage)."""
    if not names:
        return
    from itertools import groupby

    with _repo(root) as repo, repo.lock:
        by = {s.name: s for s in repo.index.stages}
        stages = [by[n] for n in names]
        for s in stages:
            s.save()
            s.commit()
        dvc_log = logging.getLogger("dvc")
        level = dvc_log.level
        dvc_log.setLevel(logging.WARNING)  # DVC's "Updating lock file" per pass: the fleet log says it
        try:
            for _, group in groupby(sorted(stages, key=lambda s: s.dvcfile.path),
                                    key=lambda s: s.dvcfile.path):
                group = list(group)
                group[0].dvcfile.dump_stages(group, update_pipeline=False)
        finally:
            dvc_log.setLevel(level)


def _clear_outs(outs: Sequence[str]) -> None:
    """Remove a stage's outputs before its command runs, as DVC does (no stale file survives a rerun)."""
    for o in outs:
        p = Path(o)
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def _progress_line(n_all: int, log: Callable[[str], None]) -> Callable[[eng.Result], None]:
    """A callback that logs `[k/n] stage: ok in 1.2 s on host` (and the error of a failure) per task."""
    done = 0

    def on_done(r: eng.Result) -> None:
        nonlocal done
        done += 1
        log(f"  [{done}/{n_all}] {r.name}: {'ok' if r.ok else 'FAILED'} in {r.seconds:.1f} s"
            + (f" on {r.where}" if r.where else "") + ("" if r.ok else f"\n    {r.error}"))

    return on_done


def fleet_repro(root: str | Path, *, engine: str = "local", workers: int = 1, address: str | None = None,
                stages: Sequence[str] = PER_DRIVE_STAGES, log: Callable[[str], None] = print) -> FleetRun:
    """Bring every per-drive stage instance up to date on `engine`; the upstream stages first via DVC."""
    root = Path(root).resolve()
    upstream, gens, needs = _layout(root, stages)
    if upstream:
        log(f"dvc repro {' '.join(upstream)} (upstream of the per-drive stages)")
        p = subprocess.run([dvc_executable(), "repro", *upstream], cwd=root)
        if p.returncode:
            raise RuntimeError(f"dvc repro {' '.join(upstream)} failed (exit {p.returncode})")
    run = FleetRun()
    failed: set[str] = set()
    for gen in gens:
        blocked = {n for n in gen if needs[n] & failed}
        run.skipped += sorted(blocked)
        t_check0 = time.perf_counter()
        todo = _stale(root, [n for n in gen if n not in blocked])
        t_check = time.perf_counter() - t_check0
        run.up_to_date += len(gen) - len(blocked) - len(todo)
        if not todo:
            continue
        log(f"{len(todo)} stage(s) to run on engine {engine!r} ({workers} worker(s)), "
            f"{len(gen) - len(todo) - len(blocked)} up to date")
        for _, _, outs in todo:
            _clear_outs(outs)
        tasks = [eng.stage_task(n, cmd, root) for n, cmd, _ in todo]
        t0 = time.perf_counter()
        results = eng.run(tasks, engine=engine, workers=workers, address=address,
                          on_done=_progress_line(len(tasks), log))
        t_run = time.perf_counter() - t0
        ok = [r.name for r in results if r.ok]
        record_stages(root, ok)
        failed |= {r.name for r in results if not r.ok}
        run.results += results
        log(f"  {len(ok)} recorded in dvc.lock, {len(results) - len(ok)} failed; DVC status {t_check:.1f} s, "
            f"run {t_run:.1f} s, record {time.perf_counter() - t0 - t_run:.1f} s")
    return run


def dvc_executable() -> str:
    """The dvc of this interpreter's environment (else the one on PATH)."""
    exe = Path(sys.executable).with_name("dvc")
    return str(exe) if exe.exists() else "dvc"
