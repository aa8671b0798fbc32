"""PID controllers of the conventional pipeline (the paper's Fig. 2 last block): speed error -> throttle /
brake, steering-wheel-angle error -> steering torque; and their gains tuned on training drives.

PID: u = kp e + I - kd dm/dt (derivative on the measurement: no kick on setpoint steps), I the integral
term (output units) += ki e dt, bounded to +-i_limit and frozen while the output saturates in the
direction the error pushes (clamping + conditional integration), u clipped to [out_min, out_max].

OPEN-LOOP fit, kept only for the paper's open-loop pair tables (pipeline.control.pairs.tune_gains ->
pipeline.evaluate.open_loop): it identifies a feedback law from data in which the human closed the loop,
so it finds the human's hold-torque feedforward rather than feedback (lateral kp ~ 0) and does not drive;
the closed loop uses gains tuned in closed loop (pipeline.evaluate.closed_loop_tune).

Tuning (`tune_longitudinal`, `tune_lateral`), deterministic: the open-loop question "which gains best
reproduce the human's commands from (setpoint - measured)". Per run the features [e, integral of e dt,
-dm/dt] are formed exactly as the PID forms them (integral from the run start, derivative 0 at its first
step; then re-formed with the fitted gains' anti-windup, iterated to a fixed point) and the human's
signed command (throttle - brake; torque) is fitted by non-negative least squares (scipy.optimize.nnls)
on the rows where it is informative: a pedal pressed beyond the deadband (rows with neither pedal only say
|u| <= deadband), not within LIMIT_MARGIN of an output limit, nor where the fitted gains' output
saturates (censored); the gains are then refined by least squares of the simulated PID's output.
Reported: the gains, the RMSE of that fit (informative rows), and the RMSE of the tuned controller re-run
(run_pid) over every row against the human. The fit is only as good as the data excite it: with frequent
saturation (frozen integral) the fixed point can be biased.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

LIMIT_MARGIN = 0.05  # tuning leaves out commands this close to the output limit (a saturated, censored value)

@dataclass(frozen=True)
class PIDGains:
    """PID gains: kp (output / error unit), ki (per error unit second), kd (output s / error unit)."""

    kp: float
    ki: float = 0.0
    kd: float = 0.0


class PID:
    """A PID with anti-windup and derivative on measurement; step() per time step, reset() per run."""

    def __init__(self, kp: float, ki: float = 0.0, kd: float = 0.0, out_min: float = -1.0,
                 out_max: float = 1.0, i_limit: float | None = None):
        """i_limit: bound of the integral term (output units; default max(|out_min|, |out_max|))."""
        if out_min >= out_max:
            raise ValueError(f"PID: out_min {out_min} must be < out_max {out_max}")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.out_min, self.out_max = float(out_min), float(out_max)
        self.i_limit = float(max(abs(out_min), abs(out_max)) if i_limit is None else i_limit)
        self.reset()

    def reset(self) -> None:
        self.integral, self._prev = 0.0, math.nan

    def step(self, setpoint: float, measured: float, dt: float) -> float:
        """One update over dt seconds -> the output, clipped to [out_min, out_max]."""
        e = setpoint - measured
        d = 0.0 if self._prev != self._prev or dt <= 0 else -self.kd * (measured - self._prev) / dt
        self._prev = measured
        p = self.kp * e
        i = min(max(self.integral + self.ki * e * dt, -self.i_limit), self.i_limit)
        u = p + i + d
        if (u > self.out_max and e > 0) or (u < self.out_min and e < 0):  # would wind up further: freeze
            i = self.integral
            u = p + i + d
        self.integral = i
        return min(max(u, self.out_min), self.out_max)


class LongitudinalPID:
    """Speed error (m/s) -> one signed command u in [-1, 1] -> (throttle, brake), never both pressed.

    throttle = u where u > deadband, brake = -u where u < -deadband, else neither (no pedal chatter
    around zero); each limited to its max."""

    def __init__(self, gains: PIDGains, *, deadband: float = 0.02, throttle_max: float = 1.0,
                 brake_max: float = 1.0, i_limit: float | None = None):
        self.pid = PID(gains.kp, gains.ki, gains.kd, -1.0, 1.0, i_limit)
        self.deadband = float(deadband)
        self.throttle_max, self.brake_max = float(throttle_max), float(brake_max)

    def reset(self) -> None:
        self.pid.reset()

    def split(self, u: float) -> tuple[float, float]:
        """Signed command -> (throttle, brake) with the deadband and limits."""
        if u > self.deadband:
            return min(u, self.throttle_max), 0.0
        if u < -self.deadband:
            return 0.0, min(-u, self.brake_max)
        return 0.0, 0.0

    def step(self, setpoint_mps: float, measured_mps: float, dt: float) -> tuple[float, float]:
        return self.split(self.pid.step(setpoint_mps, measured_mps, dt))


class LateralPID:
    """Steering-wheel-angle error (rad) -> steering torque in [-1, 1]."""

    def __init__(self, gains: PIDGains, *, i_limit: float | None = None):
        self.pid = PID(gains.kp, gains.ki, gains.kd, -1.0, 1.0, i_limit)

    def reset(self) -> None:
        self.pid.reset()

    def step(self, setpoint_rad: float, measured_rad: float, dt: float) -> float:
        return self.pid.step(setpoint_rad, measured_rad, dt)


def run_pid(controller: Any, setpoint: Any, measured: Any, dt: float) -> np.ndarray:
    """A controller (PID, LongitudinalPID, LateralPID) over one run from reset -> [T] or [T, 2] outputs."""
    controller.reset()
    step = controller.step
    out = [step(s, m, dt) for s, m in zip(np.asarray(setpoint, dtype=np.float64).tolist(),
                                          np.asarray(measured, dtype=np.float64).tolist(), strict=True)]
    return np.asarray(out, dtype=np.float64)


@dataclass(frozen=True)
class TuneResult:
    """Tuned gains; fit_rmse: the least-squares residual on the fitted rows; rmse: the tuned controller
    re-run over all rows vs the human (throttle and brake together for the longitudinal one)."""

    gains: PIDGains
    fit_rmse: float
    rmse: float
    n_fit: int
    n_rows: int


def pid_features(setpoint: Any, measured: Any, dt: float) -> np.ndarray:
    """[T, 3] features (e, integral of e dt, -dm/dt) of one run, as PID.step forms them (unclamped)."""
    sp_, m = np.asarray(setpoint, dtype=np.float64), np.asarray(measured, dtype=np.float64)
    e = sp_ - m
    integ = np.cumsum(e) * dt
    dm = np.r_[0.0, -np.diff(m) / dt]
    return np.stack([e, integ, dm], axis=1)


def _dt(run: Mapping[str, Any]) -> float:
    if "dt_s" in run:
        return float(run["dt_s"])
    return float(np.median(np.diff(np.asarray(run["t_s"], dtype=np.float64))))


def _integral_feature(g: np.ndarray, run: Mapping[str, Any], i_limit: float | None) -> np.ndarray:
    """The integral of e dt as a PID with gains g (and its anti-windup) accumulates it over the run."""
    pid = PID(*g.tolist(), -1.0, 1.0, i_limit)
    dt = _dt(run)
    out = []
    for s, m in zip(np.asarray(run["setpoint"], float).tolist(), np.asarray(run["measured"], float).tolist(),
                    strict=True):
        pid.step(s, m, dt)
        out.append(pid.integral)
    return np.asarray(out) / g[1]


def _simulate(g: np.ndarray, run: Mapping[str, Any], i_limit: float | None) -> np.ndarray:
    """A PID with gains g over one run (recorded setpoint and measured values) -> its clipped outputs."""
    return run_pid(PID(*np.asarray(g, float).tolist(), -1.0, 1.0, i_limit), run["setpoint"], run["measured"],
                   _dt(run))


def _fit(runs: Sequence[Mapping[str, Any]], target, informative, i_limit: float | None,
         iterations: int = 20) -> tuple[PIDGains, float, int]:
    """NNLS fit of the gains; the integral feature is then re-formed with the fitted gains' anti-windup
    (what the PID would really integrate), rows where those gains saturate are left out (censored), and
    the fit repeated until the gains settle; finally refined by least squares of the simulated PID's
    output (scipy least_squares, gains >= 0) on the informative rows."""
    from scipy.optimize import nnls

    F = np.concatenate([pid_features(r["setpoint"], r["measured"], _dt(r)) for r in runs])
    y = np.concatenate([target(r) for r in runs])
    base = np.concatenate([informative(r) for r in runs]) & np.isfinite(F).all(axis=1) & np.isfinite(y)
    if base.sum() < 3:
        raise ValueError(f"PID tuning: only {int(base.sum())} informative rows")
    g, keep = np.zeros(3), base
    for _ in range(iterations):
        scale = np.maximum(np.abs(F[keep]).max(axis=0), 1e-12)  # conditioning; nnls is scale-covariant
        g_new = nnls(F[keep] / scale, y[keep])[0] / scale
        done = np.allclose(g_new, g, rtol=1e-6, atol=1e-12)
        g = g_new
        if done or g[1] <= 0:
            break
        F[:, 1] = np.concatenate([_integral_feature(g, r, i_limit) for r in runs])
        keep = base & (np.abs(F @ g) < 1.0)  # where these gains saturate, the recorded value is censored
    # refine: the gains whose simulated PID (anti-windup, output clip) best reproduces the informative rows
    from scipy.optimize import least_squares

    def resid(gv: np.ndarray) -> np.ndarray:
        return np.concatenate([_simulate(gv, r, i_limit) for r in runs])[base] - y[base]

    fit = least_squares(resid, np.maximum(g, 1e-9), bounds=(0.0, np.inf), x_scale=np.maximum(g, 1e-3),
                        diff_step=1e-4, xtol=1e-8, ftol=1e-10, max_nfev=200)
    r = resid(fit.x)
    return PIDGains(*(float(v) for v in fit.x)), float(np.sqrt(np.mean(r ** 2))), int(base.sum())


def tune_longitudinal(runs: Sequence[Mapping[str, Any]], *, deadband: float = 0.02,
                      i_limit: float | None = None) -> TuneResult:
    """Gains of LongitudinalPID from training runs, each a mapping of arrays "setpoint" (m/s),
    "measured" (m/s), "throttle", "brake" and "t_s" (or a scalar "dt_s")."""

    def target(r):
        return np.asarray(r["throttle"], dtype=np.float64) - np.asarray(r["brake"], dtype=np.float64)

    def informative(r):
        u = np.abs(target(r))
        return (u > deadband) & (u < 1.0 - LIMIT_MARGIN)

    gains, fit_rmse, n_fit = _fit(runs, target, informative, i_limit)
    sq, n = 0.0, 0
    ctrl = LongitudinalPID(gains, deadband=deadband, i_limit=i_limit)
    for r in runs:
        out = run_pid(ctrl, r["setpoint"], r["measured"], _dt(r))
        err = out - np.stack([np.asarray(r["throttle"], float), np.asarray(r["brake"], float)], axis=1)
        ok = np.isfinite(err)
        sq, n = sq + float(np.sum(err[ok] ** 2)), n + int(ok.sum())
    return TuneResult(gains, fit_rmse, math.sqrt(sq / max(n, 1)), n_fit, n // 2)


def tune_lateral(runs: Sequence[Mapping[str, Any]], *, i_limit: float | None = None) -> TuneResult:
    """Gains of LateralPID from training runs, each a mapping of arrays "setpoint" (rad, steering-wheel
    angle), "measured" (rad), "torque" and "t_s" (or a scalar "dt_s")."""

    def target(r):
        return np.asarray(r["torque"], dtype=np.float64)

    def informative(r):
        return np.abs(target(r)) < 1.0 - LIMIT_MARGIN

    gains, fit_rmse, n_fit = _fit(runs, target, informative, i_limit)
    sq, n = 0.0, 0
    ctrl = LateralPID(gains, i_limit=i_limit)
    for r in runs:
        err = run_pid(ctrl, r["setpoint"], r["measured"], _dt(r)) - target(r)
        ok = np.isfinite(err)
        sq, n = sq + float(np.sum(err[ok] ** 2)), n + int(ok.sum())
    return TuneResult(gains, fit_rmse, math.sqrt(sq / max(n, 1)), n_fit, n)
