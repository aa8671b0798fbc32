"""pipeline.core.fork_pool: the results of fork_map are the serial loop's, in item order, whatever the
worker count; on_result sees them in that order in the parent; a worker's exception reaches the caller;
a fork_map inside a worker runs serially; worker counts resolve as documented."""

from __future__ import annotations

import os

import pytest

from pipeline.core.fork_pool import available_cpus, fork_map, resolve_workers


def _square_and_pid(x: int) -> tuple[int, int]:
    return x * x, os.getpid()


def test_results_in_item_order_from_other_processes():
    seen = []
    out = fork_map(_square_and_pid, range(12), workers=3, on_result=lambda item, r: seen.append(item))
    assert [r[0] for r in out] == [x * x for x in range(12)]
    assert seen == list(range(12))  # the parent's callback, in item order
    assert {r[1] for r in out} - {os.getpid()}  # the work ran in forked workers


def test_serial_for_one_worker_and_a_closure_needs_no_pickling():
    offset = 7
    out = fork_map(lambda x: (x + offset, os.getpid()), [1, 2], workers=1)
    assert out == [(8, os.getpid()), (9, os.getpid())]
    out2 = fork_map(lambda x: x + offset, [1, 2, 3], workers=2)  # a closure crosses by fork, not pickle
    assert out2 == [8, 9, 10]


def _nested(x: int) -> list[int]:
    return [r[1] for r in fork_map(_square_and_pid, [x, x + 1], workers=2)]


def test_a_fork_map_inside_a_worker_runs_there():
    for pids in fork_map(_nested, [1, 2], workers=2):
        assert len(set(pids)) == 1 and pids[0] != os.getpid()


def _fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError(f"item {x} is bad")
    return x


def test_a_worker_error_reaches_the_caller():
    with pytest.raises(ValueError, match="item 3 is bad"):
        fork_map(_fail_on_three, range(6), workers=2)
    assert fork_map(_fail_on_three, [1, 2], workers=2) == [1, 2]  # the pool state was cleaned up


def test_resolve_workers():
    assert resolve_workers(None) == available_cpus() == resolve_workers(0)
    assert resolve_workers(3) == 3
    with pytest.raises(ValueError, match="workers"):
        resolve_workers(-1)
