"""MPC path follower (the paper's second tracker): a linear MPC on the kinematic bicycle about the reference
path, solved as a sparse QP by OSQP, giving the same twist (v_cmd, omega_cmd) as pure pursuit.

Model (error coordinates relative to the path tangent at the matched point, ISO signs):
    e_y'   = v sin(e_psi)                ~ v e_psi
    e_psi' = v tan(delta) / L - v kappa
           ~ v / (L cos^2 delta_r) (delta - delta_r) + v (tan delta_r / L - kappa)
    delta' = (u - delta) / tau           (first-order steering lag, exact discretisation)
state z = (e_y, e_psi, delta), input u = commanded road-wheel angle, linearised about the reference
road-wheel angle delta_r = atan(L kappa) (clipped to lock) of the path's curvature kappa at each horizon
node (arc length advanced at the current speed) and the current speed v, horizon N steps of dt_s.
Cost: sum_k q_ey e_y^2 + q_epsi e_psi^2 (x terminal_factor at k = N) + r (u - delta_r)^2
      + r_rate (u_k - u_{k-1})^2 (u_{-1}: the previous command); bounds |u| <= lock.
Decision vector (z_0..z_N, u_0..u_{N-1}); the sparsity pattern is fixed, so each step only refreshes the
values (Ax, q, l, u) of one OSQP problem and warm-starts from the last solution.
Speed channel: not optimised; v_cmd is the path's (human's) speed `speed_preview_s` ahead at the current
speed (a simple preview standing in for a longitudinal model).
If OSQP does not return "solved" the previous command is held (counted in `n_failed`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from pipeline.control.path import VehicleGeometry
from pipeline.control.pure_pursuit import TrackerCommand

_SOLVED = ("solved", "solved inaccurate")


class MPCPathFollower:
    """Linear MPC steering on the kinematic bicycle with steering lag; reset() per run, step() per row."""

    def __init__(self, geometry: VehicleGeometry | None = None, *, horizon: int = 20, dt_s: float = 0.1,
                 q_ey: float = 1.0, q_epsi: float = 2.0, r: float = 0.5, r_rate: float = 20.0,
                 terminal_factor: float = 5.0, speed_preview_s: float = 0.5, control_dt_s: float = 0.02,
                 solve_every: int = 1, back_m: float = 1.0, ahead_m: float = 20.0,
                 eps: float = 1e-4, max_iter: int = 4000):
        """horizon x dt_s: the prediction (default 20 x 0.1 s = 2 s); q_ey (1/m^2), q_epsi, r, r_rate
        (1/rad^2): weights; control_dt_s: the step() period (for the steering estimate when no measured
        steering is given); solve_every: solve the QP every k-th step and hold u in between."""
        self.geometry = geometry or VehicleGeometry()
        self.N, self.dt_s = int(horizon), float(dt_s)
        self.speed_preview_s, self.control_dt_s = float(speed_preview_s), float(control_dt_s)
        self.solve_every = max(int(solve_every), 1)
        self.back_m, self.ahead_m = float(back_m), float(ahead_m)
        tau = max(self.geometry.steering_delay_s, 1e-6)
        self._a = math.exp(-self.dt_s / tau)  # steering lag over one horizon step
        self._a_ctrl = math.exp(-self.control_dt_s / tau)
        self._lock = self.geometry.max_road_wheel_angle_rad
        self._r, self._r_rate = float(r), float(r_rate)
        self.n_solves = self.n_failed = 0
        self.last_status = ""
        self._setup(q_ey, q_epsi, terminal_factor, eps, max_iter)
        self.reset()

    # ---- QP structure (built once) ----
    def _setup(self, q_ey: float, q_epsi: float, terminal_factor: float, eps: float, max_iter: int) -> None:
        N = self.N
        nz = 3 * (N + 1)
        self._nz, self._nx = nz, nz + N
        qz = np.tile([q_ey, q_epsi, 0.0], N + 1)
        qz[:3] = 0.0
        qz[-3:] *= terminal_factor
        D = sp.eye(N, format="csc") - sp.eye(N, k=-1, format="csc")  # u_k - u_{k-1}, row 0: u_0
        Pu = 2.0 * self._r * sp.eye(N) + 2.0 * self._r_rate * (D.T @ D)
        P = sp.block_diag([sp.diags(2.0 * qz + 1e-9), Pu], format="csc")  # tiny ridge: strictly convex
        # constraint rows: [z_0 = z_init (3)] [dynamics (3N)] [u bounds (N)]
        rows: list[int] = []
        cols: list[int] = []

        def add(r: int, c: int) -> int:
            rows.append(r)
            cols.append(c)
            return len(rows) - 1

        plus = [add(j, j) for j in range(3)]  # z_0 = z_init
        minus, vdt, gain, lag, blag = [], [], [], [], []
        for k in range(N):
            r0, z0, z1, uk = 3 + 3 * k, 3 * k, 3 * (k + 1), nz + k
            plus += [add(r0 + j, z1 + j) for j in range(3)]  # z_{k+1}
            minus.append(add(r0, z0))  # - e_y
            vdt.append(add(r0, z0 + 1))  # - v dt e_psi
            minus.append(add(r0 + 1, z0 + 1))  # - e_psi
            gain.append(add(r0 + 1, z0 + 2))  # - v dt / (L c^2) delta
            lag.append(add(r0 + 2, z0 + 2))  # - a delta
            blag.append(add(r0 + 2, uk))  # - (1 - a) u
        plus += [add(3 + 3 * N + k, nz + k) for k in range(N)]  # u bounds
        nnz = len(rows)
        A = sp.coo_matrix((np.arange(1, nnz + 1, dtype=np.float64), (rows, cols)),
                          shape=(3 + 4 * N, self._nx)).tocsc()
        self._perm = A.data.astype(np.int64) - 1  # csc position -> entry number
        self._data = np.zeros(nnz)
        self._data[plus], self._data[minus] = 1.0, -1.0
        self._data[lag], self._data[blag] = -self._a, -(1.0 - self._a)
        self._vdt, self._gain = np.array(vdt), np.array(gain)
        self._data[self._vdt] = self._data[self._gain] = -1.0  # placeholders (no explicit zeros at setup)
        A.data = self._data[self._perm]
        self._l = np.zeros(3 + 4 * N)
        self._u = np.zeros(3 + 4 * N)
        self._l[3 + 3 * N:], self._u[3 + 3 * N:] = -self._lock, self._lock
        self._q = np.zeros(self._nx)
        self._solver = osqp.OSQP()
        self._solver.setup(sp.triu(P, format="csc"), self._q, A, self._l, self._u, verbose=False,
                           eps_abs=eps, eps_rel=eps, max_iter=max_iter, polishing=False, warm_starting=True)

    def reset(self) -> None:
        """Start a new run: search from the path's start, no previous command, steering estimate 0."""
        self._hint, self._u_prev, self._delta_est, self._count = 0, 0.0, 0.0, 0

    def _solve(self, e_y: float, e_psi: float, delta: float, v: float, kappa: np.ndarray) -> float:
        L, N, dt = self.geometry.wheelbase_m, self.N, self.dt_s
        delta_r = np.clip(np.arctan(L * kappa), -self._lock, self._lock)
        c2 = np.cos(delta_r) ** 2
        g = v * dt / (L * c2)
        self._data[self._vdt] = -v * dt
        self._data[self._gain] = -g
        w = np.zeros((N, 3))
        w[:, 1] = -g * delta_r + v * dt * (np.tan(delta_r) / L - kappa)
        eq = np.r_[e_y, e_psi, delta, w.ravel()]
        self._l[:3 + 3 * N] = eq
        self._u[:3 + 3 * N] = eq
        self._q[self._nz:] = -2.0 * self._r * delta_r
        self._q[self._nz] -= 2.0 * self._r_rate * self._u_prev
        self._solver.update(q=self._q, l=self._l, u=self._u, Ax=self._data[self._perm])
        res = self._solver.solve(raise_error=False)
        self.n_solves += 1
        self.last_status = str(res.info.status)
        if self.last_status not in _SOLVED or res.x is None or not np.isfinite(res.x[self._nz]):
            self.n_failed += 1
            return self._u_prev
        return float(np.clip(res.x[self._nz], -self._lock, self._lock))

    def step(self, path: Any, x_m: float, y_m: float, yaw_rad: float, speed_mps: float,
             steer_rad: float | None = None) -> TrackerCommand:
        """One time step. steer_rad: the measured steering-wheel angle (rad); None: the controller's own
        estimate (its commands through the steering lag)."""
        i = path.nearest(x_m, y_m, self._hint, back_m=self.back_m, ahead_m=self.ahead_m)
        self._hint = i
        s0, e_y, e_psi = path.frenet(i, x_m, y_m, yaw_rad)
        v = max(float(speed_mps), 0.0)
        if steer_rad is not None and math.isfinite(steer_rad):
            delta = float(steer_rad) / self.geometry.steering_ratio
        else:
            delta = self._delta_est
        if self._count % self.solve_every == 0:
            kappa = path.curvature_at(s0 + v * self.dt_s * np.arange(self.N))
            self._u_prev = self._solve(e_y, e_psi, delta, v, kappa)
        self._count += 1
        self._delta_est = self._a_ctrl * delta + (1.0 - self._a_ctrl) * self._u_prev
        v_cmd = float(path.at_s(s0 + v * self.speed_preview_s)[3])
        return TrackerCommand(v_cmd, v_cmd * math.tan(self._u_prev) / self.geometry.wheelbase_m, i)
