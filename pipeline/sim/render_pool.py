"""Render camera frames on every core: worker processes each build the scene once, frames come back in order.

Rendering is the simulator's bottleneck (a few ms per frame, Python-bound), so a drive's frames are cut
into chunks rendered by a spawn-started process pool; at most `2 * workers` chunks are in flight, so
memory stays bounded. Output is identical to `RoadScene.render_many` (frames are a pure function of
the pose and the frame index).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections import deque
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from pipeline.sim.camera import CameraParams, Lighting, RoadScene

_SCENE: RoadScene | None = None


def _init(road: tuple[np.ndarray, ...], lighting: Lighting) -> None:
    global _SCENE
    _SCENE = RoadScene(*road, lighting=lighting)


def _render(args: tuple[np.ndarray, np.ndarray, np.ndarray, CameraParams, int]) -> list[np.ndarray]:
    xs, ys, yaws, cam, start = args
    assert _SCENE is not None
    return list(_SCENE.render_many(xs, ys, yaws, cam, start))


def default_workers(n_frames: int) -> int:
    """One process per core for long drives; in-process for short ones (a worker costs ~1 s to start).

    Worker processes are spawned: they import the `__main__` module, so a script that renders must keep
    its work under `if __name__ == "__main__":`.
    """
    return 1 if n_frames < 1500 else max(1, min(os.cpu_count() or 1, 8))


def render_frames_parallel(road: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], lighting: Lighting,
                           xs: np.ndarray, ys: np.ndarray, yaws: np.ndarray, cam: CameraParams, *,
                           workers: int | None = None, chunk: int = 200) -> Iterator[np.ndarray]:
    """Frames along the poses (xs, ys, yaws), in order; `road` = (x, y, heading, lane_width) arrays."""
    n = len(xs)
    workers = default_workers(n) if workers is None else workers
    if workers <= 1:
        yield from RoadScene(*road, lighting=lighting).render_many(xs, ys, yaws, cam, 0)
        return
    ctx = mp.get_context("spawn")  # fork would inherit polars/OpenCV thread pools
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init, initargs=(road, lighting)) as pool:
        pending: deque = deque()
        for start in range(0, n, chunk):
            sl = slice(start, start + chunk)
            pending.append(pool.submit(_render, (xs[sl], ys[sl], yaws[sl], cam, start)))
            if len(pending) >= 2 * workers:
                yield from pending.popleft().result()
        while pending:
            yield from pending.popleft().result()
