"""Execution engines for per-drive work: run a list of independent commands (one per drive) here, serially
or a few at a time, or as one Ray task each on a Ray cluster, and say which failed and why.

A task is the drive's own DVC stage command (`python stages/decode.py kia train_01`), so every engine
writes the same bytes to the same hive layout: the engine only decides where and when it runs. A failed
task (non-zero exit, a killed worker) is reported with its error and leaves the other tasks alone.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ENGINES = ("local", "ray")
RAY_EXTRA = "pip install -e '.[ray]'"


@dataclass(frozen=True)
class Task:
    """One unit of per-drive work: `argv` run in `cwd`; `name` is the DVC stage it reproduces."""

    name: str
    argv: tuple[str, ...]
    cwd: str = "."


@dataclass(frozen=True)
class Result:
    """What became of a task: `ok`, its exit code (None when the worker died), seconds and error text."""

    name: str
    ok: bool
    returncode: int | None
    seconds: float
    error: str = ""
    where: str = ""


def _tail(text: str, lines: int = 6) -> str:
    return "\n".join(text.strip().splitlines()[-lines:])


def run_task(task: Task) -> Result:
    """Run one task in a subprocess; its stdout and stderr are kept only to explain a failure."""
    t0 = time.perf_counter()
    p = subprocess.run(list(task.argv), cwd=task.cwd, capture_output=True, text=True)
    where = os.uname().nodename
    return Result(task.name, p.returncode == 0, p.returncode, round(time.perf_counter() - t0, 3),
                  "" if p.returncode == 0 else _tail(p.stderr or p.stdout), where)


def run_local(tasks: Sequence[Task], workers: int = 1,
              on_done: Callable[[Result], None] | None = None) -> list[Result]:
    """The tasks on this machine, `workers` subprocesses at a time (1: one after another)."""
    results: dict[str, Result] = {}
    if workers <= 1:
        for t in tasks:
            results[t.name] = r = run_task(t)
            if on_done:
                on_done(r)
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:  # threads only wait on their subprocess
            for fut in as_completed([pool.submit(run_task, t) for t in tasks]):
                r = fut.result()
                results[r.name] = r
                if on_done:
                    on_done(r)
    return [results[t.name] for t in tasks]


def import_ray():
    """Ray, or a clear error naming the extra that installs it."""
    try:
        import ray
    except ImportError:
        raise RuntimeError(f"engine 'ray' needs Ray, which is an optional extra: {RAY_EXTRA}") from None
    return ray


@contextlib.contextmanager
def ray_session(workers: int, address: str | None = None, log_to_driver: bool = False) -> Iterator[Any]:
    """Ray connected to the cluster at `address` (else $RAY_ADDRESS), or to a local cluster of `workers`
    CPUs started here and stopped on exit (an already connected Ray is used as it is)."""
    ray = import_ray()
    address = address or os.environ.get("RAY_ADDRESS") or None
    started = not ray.is_initialized()
    if started:
        kw = {"address": address} if address else {"num_cpus": workers, "include_dashboard": False}
        ray.init(**kw, log_to_driver=log_to_driver, configure_logging=False)
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def run_ray(tasks: Sequence[Task], workers: int = 2, address: str | None = None,
            on_done: Callable[[Result], None] | None = None) -> list[Result]:
    """One Ray task per drive on the cluster at `address` (else $RAY_ADDRESS), or on a local cluster of
    `workers` CPUs started for the run. The repo and its data must sit at the same path on every node
    (a shared filesystem); a killed worker fails its task only (no retry, so a rerun shows it)."""
    with ray_session(workers, address, log_to_driver=False) as ray:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        results = _drain_ray(ray, {remote.remote(t): t for t in tasks}, on_done)
        return [results[t.name] for t in tasks]


def _drain_ray(ray: Any, pending: dict, on_done: Callable[[Result], None] | None) -> dict[str, Result]:
    """Wait for Ray refs (ref -> its Task or Call) one at a time; a dead worker fails its unit only."""
    results: dict[str, Result] = {}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        unit = pending.pop(done[0])
        try:
            r = ray.get(done[0])
        except Exception as exc:  # the worker died or Ray could not run the task
            r = Result(unit.name, False, None, 0.0, f"{type(exc).__name__}: {_tail(str(exc), 3)}")
        results[unit.name] = r
        if on_done:
            on_done(r)
    return results


def run(tasks: Sequence[Task], engine: str = "local", workers: int = 1, address: str | None = None,
        on_done: Callable[[Result], None] | None = None) -> list[Result]:
    """Run `tasks` on `engine` (local | ray); results in the order of `tasks`."""
    if engine not in ENGINES:
        raise ValueError(f"engine {engine!r}: expected one of {', '.join(ENGINES)}")
    if engine == "ray":
        return run_ray(tasks, workers=max(1, workers), address=address, on_done=on_done)
    return run_local(tasks, workers=workers, on_done=on_done)


def stage_task(name: str, cmd: str, root: str | Path) -> Task:
    """The task that reproduces DVC stage `name`: its `cmd`, with `python` this interpreter."""
    import shlex

    argv = shlex.split(cmd)
    if argv and argv[0] == "python":
        argv[0] = sys.executable
    return Task(name, tuple(argv), str(Path(root).resolve()))


# --- in-Python per-drive work (the layer runner's engines) ----------------------------------------------

CALL_ENGINES = ("inprocess", "local", "ray")


@dataclass(frozen=True)
class Call:
    """One unit of in-Python per-drive work: `fn(*args)`; `name` is the drive. For the `local` and `ray`
    engines `fn` and `args` must pickle (a module-level function)."""

    name: str
    fn: Callable[..., object]
    args: tuple = ()


def run_call(call: Call) -> Result:
    """Run one call; an exception fails it (exit 1) with its type, message and traceback's tail."""
    import traceback

    t0 = time.perf_counter()
    try:
        call.fn(*call.args)
    except Exception as exc:
        text = f"{type(exc).__name__}: {exc}\n{_tail(traceback.format_exc(), 4)}"
        return Result(call.name, False, 1, round(time.perf_counter() - t0, 3), text, os.uname().nodename)
    return Result(call.name, True, 0, round(time.perf_counter() - t0, 3), "", os.uname().nodename)


def _calls_in_processes(calls: Sequence[Call], workers: int,
                        on_done: Callable[[Result], None] | None) -> dict[str, Result]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    results: dict[str, Result] = {}
    ctx = multiprocessing.get_context("spawn")  # no fork of a process that may hold threads
    with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=ctx) as pool:
        futs = {pool.submit(run_call, c): c for c in calls}
        for fut in as_completed(futs):
            c = futs[fut]
            try:
                r = fut.result()
            except Exception as exc:  # the worker process died (killed, out of memory)
                r = Result(c.name, False, None, 0.0, f"{type(exc).__name__}: {_tail(str(exc), 3)}")
            results[c.name] = r
            if on_done:
                on_done(r)
    return results


def _calls_on_ray(calls: Sequence[Call], workers: int, address: str | None,
                  on_done: Callable[[Result], None] | None) -> dict[str, Result]:
    with ray_session(workers, address, log_to_driver=False) as ray:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_call)
        return _drain_ray(ray, {remote.remote(c): c for c in calls}, on_done)


def run_calls(calls: Sequence[Call], engine: str = "inprocess", workers: int = 1, address: str | None = None,
              on_done: Callable[[Result], None] | None = None) -> list[Result]:
    """Run `calls` on `engine`: inprocess (one after another here), local (`workers` spawned processes)
    or ray (one Ray task each); results in the order of `calls`, `on_done` as each finishes."""
    if engine not in CALL_ENGINES:
        raise ValueError(f"engine {engine!r}: expected one of {', '.join(CALL_ENGINES)}")
    if not calls:
        return []
    if engine == "inprocess":
        results = {}
        for c in calls:
            results[c.name] = r = run_call(c)
            if on_done:
                on_done(r)
    elif engine == "local":
        results = _calls_in_processes(calls, workers, on_done)
    else:
        results = _calls_on_ray(calls, max(1, workers), address, on_done)
    return [results[c.name] for c in calls]
