"""PID controllers: integral action removes the steady-state error, anti-windup bounds and freezes the
integral, derivative on measurement, the pedal split (deadband, never both pedals), and the least-squares
tuning recovers known gains from synthetic training data."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.control.pid import (
    PID,
    LateralPID,
    LongitudinalPID,
    PIDGains,
    run_pid,
    tune_lateral,
    tune_longitudinal,
)

DT = 0.02


def _first_order(pid: PID, setpoint: float, *, gain: float = 1.0, tau_s: float = 0.5, t_s: float = 20.0):
    """Closed loop with y' = (gain u - y) / tau; returns the output trace."""
    y, ys = 0.0, []
    for _ in range(int(t_s / DT)):
        u = pid.step(setpoint, y, DT)
        y += DT * (gain * u - y) / tau_s
        ys.append(y)
    return np.array(ys)


def test_integral_removes_steady_state_error():
    ys = _first_order(PID(0.5, 1.0, 0.0, -2.0, 2.0), 1.0)
    assert abs(ys[-1] - 1.0) < 1e-3
    p_only = _first_order(PID(0.5, 0.0, 0.0, -2.0, 2.0), 1.0)
    assert abs(p_only[-1] - 0.5 / 1.5) < 1e-3  # P alone settles at kp / (1 + kp)


def test_anti_windup_freezes_and_bounds_the_integral():
    pid = PID(2.0, 1.0, 0.0, -1.0, 1.0)
    ys = _first_order(pid, 1.0, gain=0.5, t_s=10.0)  # unreachable: y <= 0.5 while u saturates at 1
    assert ys[-1] == pytest.approx(0.5, abs=1e-3)
    assert pid.integral == 0.0  # saturated in the error's direction from the first step: frozen
    pid = PID(0.0, 1.0, 0.0, -1.0, 1.0, i_limit=0.3)
    outs = [pid.step(1.0, 0.0, DT) for _ in range(200)]
    assert max(outs) == pytest.approx(0.3) and pid.integral == pytest.approx(0.3)
    pid = PID(0.0, 1.0, 0.0, -1.0, 1.0)  # no clamp beyond the output range: a long windup recovers fast
    for _ in range(500):
        pid.step(1.0, 0.0, DT)
    assert pid.integral <= 1.0 + 1e-12
    assert pid.step(-1.0, 0.0, DT) < 1.0


def test_derivative_on_measurement_has_no_setpoint_kick():
    pid = PID(0.0, 0.0, 1.0)
    pid.step(0.0, 0.0, DT)
    assert pid.step(5.0, 0.0, DT) == 0.0
    assert pid.step(5.0, 0.01, DT) == pytest.approx(-0.5)


def test_deadband_and_pedal_split():
    ctrl = LongitudinalPID(PIDGains(1.0), deadband=0.05)
    assert ctrl.step(10.03, 10.0, DT) == (0.0, 0.0)
    ctrl.reset()
    assert ctrl.step(9.97, 10.0, DT) == (0.0, 0.0)
    ctrl.reset()
    assert ctrl.step(10.1, 10.0, DT) == pytest.approx((0.1, 0.0))
    ctrl.reset()
    assert ctrl.step(9.9, 10.0, DT) == pytest.approx((0.0, 0.1))
    rng = np.random.default_rng(0)
    out = run_pid(LongitudinalPID(PIDGains(0.5, 0.2, 0.05), brake_max=0.8), rng.normal(5, 3, 3000),
                  rng.normal(5, 3, 3000), DT)
    assert out.shape == (3000, 2)
    assert np.all(np.minimum(out[:, 0], out[:, 1]) == 0.0)  # never both
    assert out[:, 0].max() <= 1.0 and out[:, 1].max() <= 0.8 and out.min() >= 0.0
    assert (out[:, 0] > 0).any() and (out[:, 1] > 0).any()


def _synthetic_longitudinal(gains: PIDGains, seed: int, n: int = 6000) -> dict:
    """A car (a = 2 throttle - 4 brake - 0.05 v) driven by a known PID plus pedal noise."""
    rng = np.random.default_rng(seed)
    knots = rng.uniform(0.0, 15.0, n // 500 + 2)  # ramps within the car's acceleration: rare saturation
    knots[0] = 0.0  # from rest, as the car starts
    sp_ = np.interp(np.arange(n), np.arange(len(knots)) * 500, knots)
    ctrl = LongitudinalPID(gains, deadband=0.02)
    v, meas, thr, brk = 0.0, [], [], []
    for k in range(n):
        meas.append(v)
        t, b = ctrl.split(ctrl.pid.step(sp_[k], v, DT) + rng.normal(0.0, 0.005))  # noise after the clip
        thr.append(t)
        brk.append(b)
        v = max(v + DT * (2.0 * t - 4.0 * b - 0.05 * v), 0.0)
    return {"setpoint": sp_, "measured": np.array(meas), "throttle": np.array(thr), "brake": np.array(brk),
            "t_s": np.arange(n) * DT}


def _synthetic_lateral(gains: PIDGains, seed: int, n: int = 6000) -> dict:
    """A steering column (theta' = (3 torque - theta) / 0.3) driven by a known PID plus torque noise."""
    rng = np.random.default_rng(seed)
    knots = rng.normal(0.0, 0.4, n // 150 + 2)
    sp_ = np.interp(np.arange(n), np.arange(len(knots)) * 150, knots)
    ctrl = LateralPID(gains)
    th, meas, torque = 0.0, [], []
    for k in range(n):
        meas.append(th)
        u = float(np.clip(ctrl.step(sp_[k], th, DT) + rng.normal(0.0, 0.005), -1.0, 1.0))
        torque.append(u)
        th += DT * (3.0 * u - th) / 0.3
    return {"setpoint": sp_, "measured": np.array(meas), "torque": np.array(torque), "dt_s": DT}


def _close(got: PIDGains, want: PIDGains, rel: float = 0.10) -> None:
    for k in ("kp", "ki", "kd"):
        assert getattr(got, k) == pytest.approx(getattr(want, k), rel=rel), (k, got, want)


def test_tune_longitudinal_recovers_known_gains():
    want = PIDGains(0.3, 0.05, 0.02)
    runs = [_synthetic_longitudinal(want, seed) for seed in (1, 2)]
    res = tune_longitudinal(runs, deadband=0.02)
    _close(res.gains, want)
    assert res.fit_rmse < 0.01 and res.rmse < 0.05 and res.n_rows == 12000
    assert tune_longitudinal(runs, deadband=0.02) == res  # deterministic


def test_tune_lateral_recovers_known_gains():
    want = PIDGains(0.8, 0.2, 0.05)
    runs = [_synthetic_lateral(want, seed) for seed in (3, 4)]
    res = tune_lateral(runs)
    _close(res.gains, want)
    assert res.fit_rmse < 0.01
    wrong = tune_lateral([{**r, "torque": -r["torque"]} for r in runs])  # not a PID of this sign: no fit
    assert wrong.fit_rmse > 5 * res.fit_rmse
