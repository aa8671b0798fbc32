"""The controllers of the closed loop: the tracker's commands (v_cmd, steering-wheel angle) and the car's
measured speed and steering-wheel angle -> normalised throttle [0, 1], brake [0, 1], torque [-1, 1].

- `NNPedals` (the paper's PP+NN / MPC+NN): the commands are the net's (speed_mps, steer_rad) inputs; the
  measured state is not used.
- `PIDPedals` (PP+PID / MPC+PID): LongitudinalPID on the speed error; LateralPID on the steering-wheel
  angle error plus a torque feedforward: the vehicle model's steady-state column torque holding the
  commanded road-wheel angle at the measured speed (pipeline.sim.vehicle.steady_state_column_torque_nm),
  normalised by the torque channel's full scale. Gains: tuned in closed loop
  (pipeline.evaluate.closed_loop_tune), or anything pairs._gains reads.
- `N2CPIDPedals` (N2C feedforward + PID feedback): the net's command on the tracker's commands plus the
  PIDs' correction on the measured speed / steering error (signed pedal command: throttle - brake).

Every controller has reset() (per run), step(...) and hold() (the loop holds the brake at a standstill:
the PIDs then drop their longitudinal integral so the car moves off without a wound-up throttle).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from pipeline.control.pid import LateralPID, LongitudinalPID

TorqueFeedforward = Callable[[float, float], float]  # (speed m/s, steering-wheel command rad) -> torque


def column_torque_feedforward(vehicle: Any, torque_full_nm: float) -> TorqueFeedforward:
    """The normalised steady-state column torque holding steering-wheel angle `steer_cmd` at speed `v`
    (the vehicle model's linear steady state; no column friction) of a VehicleParams."""
    from pipeline.sim.vehicle import steady_state_column_torque_nm

    ratio, full = float(vehicle.steering_ratio), float(torque_full_nm)

    def ff(v_mps: float, steer_cmd_rad: float) -> float:
        return steady_state_column_torque_nm(vehicle, v_mps, steer_cmd_rad / ratio) / full

    return ff


class NNPedals:
    """N2C behind a tracker (PP+NN / MPC+NN): the commands are the net's (speed_mps, steer_rad) inputs;
    the measured state is not used (the net was trained on measured (speed, steering) -> pedals/torque)."""

    def __init__(self, model: Any):
        """model: an N2CController, a pipeline.models LoadedModel, or a model path."""
        from pipeline.control import n2c_controller

        self.n2c = model if isinstance(model, n2c_controller.N2CController) else \
            n2c_controller.N2CController(model)
        if sorted(self.n2c.inputs) != ["speed_mps", "steer_rad"]:
            raise ValueError(f"closed loop feeds (speed_mps, steer_rad); the model takes {self.n2c.inputs}")
        try:
            self._order = [self.n2c.targets.index(t) for t in ("throttle", "brake", "torque")]
        except ValueError:
            raise ValueError(f"the model's targets {self.n2c.targets} are not throttle, brake, "
                             "torque") from None

    def reset(self) -> None:
        self.n2c.reset()

    def hold(self) -> None:
        """The loop holds the brake: the net keeps its state (it sees the commands throughout)."""

    def step(self, v_cmd_mps: float, steer_cmd_rad: float, speed_mps: float, steer_rad: float,
             dt_s: float) -> tuple[float, float, float]:
        out = self.n2c.step(speed_mps=v_cmd_mps, steer_rad=steer_cmd_rad)
        i, j, k = self._order
        return float(out[i]), float(out[j]), float(out[k])


class PIDPedals:
    """The conventional controllers (PP+PID / MPC+PID): LongitudinalPID on speed, LateralPID on the
    steering-wheel angle (+ the column-torque feedforward), setpoints = the tracker's commands."""

    def __init__(self, gains: Mapping[str, Any], *, deadband: float = 0.02,
                 feedforward: TorqueFeedforward | None = None):
        """gains: {"longitudinal", "lateral"} -> PIDGains / TuneResult / dict; feedforward: the lateral
        torque feedforward (column_torque_feedforward) or None (pure feedback)."""
        from pipeline.control.pairs import _gains

        self.lon = LongitudinalPID(_gains(gains, "longitudinal"), deadband=deadband)
        self.lat = LateralPID(_gains(gains, "lateral"))
        self.feedforward = feedforward

    def reset(self) -> None:
        self.lon.reset()
        self.lat.reset()

    def hold(self) -> None:
        self.lon.reset()

    def step(self, v_cmd_mps: float, steer_cmd_rad: float, speed_mps: float, steer_rad: float,
             dt_s: float) -> tuple[float, float, float]:
        thr, brk = self.lon.step(v_cmd_mps, speed_mps, dt_s)
        tq = self.lat.step(steer_cmd_rad, steer_rad, dt_s)
        if self.feedforward is not None:
            tq = min(max(tq + self.feedforward(speed_mps, steer_cmd_rad), -1.0), 1.0)
        return thr, brk, tq


class N2CPIDPedals:
    """N2C feedforward + PID feedback: the net's (throttle - brake, torque) on the tracker's commands plus
    the PIDs' output on the measured speed and steering-wheel errors; never both pedals at once."""

    def __init__(self, model: Any, gains: Mapping[str, Any], *, deadband: float = 0.02):
        """model: as NNPedals; gains: as PIDPedals (the closed-loop tuned PID gains)."""
        from pipeline.control.pairs import _gains
        from pipeline.control.pid import PID

        self.nn = model if isinstance(model, NNPedals) else NNPedals(model)
        g_lon, g_lat = _gains(gains, "longitudinal"), _gains(gains, "lateral")
        self.lon = PID(g_lon.kp, g_lon.ki, g_lon.kd, -1.0, 1.0)
        self.lat = PID(g_lat.kp, g_lat.ki, g_lat.kd, -1.0, 1.0)
        self.deadband = float(deadband)

    def reset(self) -> None:
        self.nn.reset()
        self.lon.reset()
        self.lat.reset()

    def hold(self) -> None:
        self.lon.reset()

    def step(self, v_cmd_mps: float, steer_cmd_rad: float, speed_mps: float, steer_rad: float,
             dt_s: float) -> tuple[float, float, float]:
        thr, brk, tq = self.nn.step(v_cmd_mps, steer_cmd_rad, speed_mps, steer_rad, dt_s)
        u = min(max(thr - brk + self.lon.step(v_cmd_mps, speed_mps, dt_s), -1.0), 1.0)
        tq = min(max(tq + self.lat.step(steer_cmd_rad, steer_rad, dt_s), -1.0), 1.0)
        if u > self.deadband:
            return u, 0.0, tq
        if u < -self.deadband:
            return 0.0, -u, tq
        return 0.0, 0.0, tq
