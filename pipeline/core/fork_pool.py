"""One function over many independent items in forked worker processes, the results in item order.

Why fork: the closed loop's runs share large read-only state (routes, loaded nets) that a forked worker
inherits for free, and a closure needs no pickling (only each item's index and its result cross). The
results are the same as a serial loop's because each item's work is a pure function of the item: the
worker count changes when, never what (tests/test_fork_pool.py). Serial where fork is unavailable, for
one worker or one item, and inside a worker (no nested pools).
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")

_WORK: tuple[Callable[[Any], Any], list[Any]] | None = None  # (fn, items), inherited by the forked workers
_IN_WORKER = False


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # macOS, Windows
        return max(os.cpu_count() or 1, 1)


def resolve_workers(workers: int | None) -> int:
    """`workers` as a count: None or 0 is every available CPU; otherwise at least 1."""
    if workers is None or int(workers) == 0:
        return available_cpus()
    if int(workers) < 0:
        raise ValueError(f"workers must be >= 0 (0 or null: every CPU), got {workers}")
    return int(workers)


def _init_worker() -> None:
    global _IN_WORKER
    _IN_WORKER = True
    torch = sys.modules.get("torch")
    if torch is not None:  # a forked worker keeps one intra-op thread: the parallelism is the processes
        torch.set_num_threads(1)


def _run_index(i: int) -> Any:
    assert _WORK is not None, "fork_map's work was not inherited (not a forked worker?)"
    fn, items = _WORK
    return fn(items[i])


def fork_map(fn: Callable[[T], R], items: Iterable[T], workers: int | None = 1,
             on_result: Callable[[T, R], None] | None = None) -> list[R]:
    """[fn(item) for item in items], `workers` processes at a time (None/0: every CPU), in item order;
    `on_result(item, result)` runs in this process, in item order, as results arrive. An exception in a
    worker is raised here (the remaining items are abandoned)."""
    global _WORK
    items = list(items)
    n = min(resolve_workers(workers), len(items))
    if n <= 1 or _IN_WORKER or "fork" not in multiprocessing.get_all_start_methods():
        out: list[R] = []
        for item in items:
            r = fn(item)
            if on_result is not None:
                on_result(item, r)
            out.append(r)
        return out
    if _WORK is not None:
        raise RuntimeError("fork_map is not re-entrant in the parent process")
    _WORK = (fn, items)
    try:
        with multiprocessing.get_context("fork").Pool(n, initializer=_init_worker) as pool:
            out = []
            for i, r in enumerate(pool.imap(_run_index, range(len(items)), chunksize=1)):
                if on_result is not None:
                    on_result(items[i], r)
                out.append(r)
            return out
    finally:
        _WORK = None
