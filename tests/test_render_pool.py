"""The parallel renderer gives exactly the frames of the in-process one, in order."""

from __future__ import annotations

import numpy as np

from pipeline.sim.camera import CameraParams, Lighting, RoadScene
from pipeline.sim.render_pool import render_frames_parallel
from pipeline.sim.road import generate_road


def test_parallel_frames_equal_serial_frames():
    road = generate_road("test", length_m=400.0)
    arrays = (road.x_m, road.y_m, road.heading_rad, road.lane_width_m)
    light = Lighting(kind="shadows", seed=4)
    cam = CameraParams(width=48, height=24)
    k = np.arange(0, 300, 12)
    xs, ys, yaws = road.x_m[k], road.y_m[k], road.heading_rad[k] + 0.02 * np.sin(k)
    serial = list(RoadScene(*arrays, lighting=light).render_many(xs, ys, yaws, cam, 0))
    parallel = list(render_frames_parallel(arrays, light, xs, ys, yaws, cam, workers=2, chunk=7))
    assert len(parallel) == len(serial) == len(k)
    assert all(np.array_equal(a, b) for a, b in zip(serial, parallel, strict=True))
    assert len({a.tobytes() for a in serial}) > 1  # the poses differ, so must the frames
