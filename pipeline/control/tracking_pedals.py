"""The tracking N2C as a closed-loop controller (issue 22, 4c): no PID; the net closes the loop itself.

Per step the net (pipeline.models.tracking.TrackingNet, trained by hindsight relabelling) gets
- the MEASURED speed and steering-wheel angle of the car at its history offsets (a buffer of the last
  steps; before a run has that much past, its first sample repeated, as the nets' causal history);
- the DESIRED speed at its speed offsets: what the loop last gave `preview()` (the virtual leader's speed
  over the next steps, pipeline.evaluate.closed_loop), else the tracker's speed command held;
- the DESIRED steering-wheel angle at its steer offsets: the tracker's command (pure pursuit's or the
  MPC's), held.
Outputs are only clipped to the target ranges (no one-pedal rule: the table's "both pedals" column shows
the net's own cross-talk; releasing the smaller pedal changed nothing measurable on the smoke routes).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


class TrackingPedals:
    """PP+TN / MPC+TN: reset() per run, preview(v_future) then step(...) per control step, hold()."""

    def __init__(self, model: Any):
        """model: a pipeline.models LoadedModel of net "tracking", or its file."""
        from pipeline.models import LoadedModel, load

        if not isinstance(model, LoadedModel):
            model = load(model)
        if model.name != "tracking":
            raise ValueError(f"TrackingPedals needs a tracking N2C (net 'tracking'), got {model.name!r}")
        net = model.module
        self.rate_hz = float(model.meta.get("rate_hz", 50.0))
        self.history_offsets = np.asarray(net.history_offsets, dtype=np.int64)
        self.preview_steps = np.asarray(net.speed_offsets, dtype=np.int64)  # what preview() is given
        self._n_steer = len(net.steer_offsets)
        self._depth = int(-self.history_offsets.min()) + 1
        self._idx = self._depth - 1 + self.history_offsets  # positions in the buffer (oldest first)
        self._f = net.numpy_forward()
        self.reset()

    def reset(self) -> None:
        self._v = np.zeros(self._depth)
        self._s = np.zeros(self._depth)
        self._started = False
        self._v_future: np.ndarray | None = None

    def hold(self) -> None:
        """The loop holds the brake: the history goes on (the car's measured state keeps arriving)."""

    def preview(self, v_future_mps: Any) -> None:
        """The desired speed at `preview_steps` steps ahead, for the next step() only."""
        v = np.asarray(v_future_mps, dtype=np.float64).reshape(-1)
        if len(v) != len(self.preview_steps):
            raise ValueError(f"preview needs {len(self.preview_steps)} speeds, got {len(v)}")
        self._v_future = v

    def step(self, v_cmd_mps: float, steer_cmd_rad: float, speed_mps: float, steer_rad: float,
             dt_s: float) -> tuple[float, float, float]:
        if not math.isclose(float(dt_s) * self.rate_hz, 1.0, rel_tol=1e-6):
            raise ValueError(f"the tracking N2C was trained at {self.rate_hz} Hz; the loop steps {dt_s} s")
        if not self._started:
            self._v[:], self._s[:], self._started = speed_mps, steer_rad, True
        else:
            self._v[:-1], self._s[:-1] = self._v[1:], self._s[1:]
            self._v[-1], self._s[-1] = speed_mps, steer_rad
        n = len(self.preview_steps)
        v_fut = self._v_future if self._v_future is not None else np.full(n, float(v_cmd_mps))
        self._v_future = None
        x = np.concatenate([self._v[self._idx], self._s[self._idx], v_fut,
                            np.full(self._n_steer, float(steer_cmd_rad))])
        thr, brk, tq = (float(v) for v in self._f(x))
        return min(max(thr, 0.0), 1.0), min(max(brk, 0.0), 1.0), min(max(tq, -1.0), 1.0)
