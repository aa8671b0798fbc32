"""A human-like driver model: preview steering through the arms, curve/limit/stop-aware speed, two pedals.

Lateral: pure pursuit from the rear axle to the lane-centre point `max(min_lookahead_m, v * preview_time_s)`
ahead, plus the understeer the driver knows (delta = atan(L k) + K_us v^2 k), decided with a reaction
delay and rate-limited; the arms then track that steering-wheel angle with a neuromuscular impedance,
    T_d = T_hold(theta_des, v) + K_arm (theta_des - theta) - B_arm theta' + n_T,
where T_hold is the driver's internal model of the torque that holds a steady turn (vehicle module).
Longitudinal: a target speed from a precomputed profile (posted limit x style factor, curve speed
sqrt(a_lat / |k|), and anticipatory deceleration at `decel_comfort` towards every lower limit or curve),
capped by a stop curve sqrt(2 a d) towards the next stop line; a_des = k_v (v_target - v) plus the
profile's own deceleration, decided with the reaction delay; an inverse vehicle model turns a_des into
a pedal target; one foot: throttle and brake are never pressed together and changing pedal takes
`foot_transfer_s`; each pedal is smoothed by a first-order lag and rate limits.
Noise: each output carries a first-order Gauss-Markov (band-limited) noise of known RMS, precomputed
from the seed. Pedal noise scales with the pedal's own travel (none when released); the noise
actually applied (after clipping to the pedal's range) is what the simulator records and reports.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from pipeline.sim.road import Road, RoadTracker
from pipeline.sim.vehicle import (
    GRAVITY_MPS2,
    SimVehicle,
    VehicleParams,
    max_motor_torque_nm,
    zero_pedal_torque_nm,
)

THROTTLE_NOISE_FULL = 0.05  # pedal noise grows linearly with travel up to this throttle fraction
BRAKE_NOISE_FULL_PA = 2.0e5  # ... and up to this brake pressure


@dataclass(frozen=True)
class DriverStyle:
    """A driver's style; `DriverStyle.preset(name)` or `.from_aggressiveness(a)` build consistent sets."""

    name: str = "normal"
    aggressiveness: float = 0.5  # 0 calm ... 1 sporty (the knob the other values were derived from)
    preview_time_s: float = 1.0  # steering look-ahead time
    min_lookahead_m: float = 5.0  # steering look-ahead at walking pace
    reaction_delay_s: float = 0.2  # perception -> decision delay (steering and speed decisions)
    max_steer_rate_radps: float = 6.0  # steering-wheel target rate limit
    lateral_accel_comfort_mps2: float = 2.0  # curve speed sqrt(a / |k|)
    decel_comfort_mps2: float = 1.5  # anticipatory deceleration for curves, limits and stops
    accel_comfort_mps2: float = 1.3  # preferred acceleration
    max_decel_mps2: float = 4.0  # hardest deceleration the driver asks for in normal driving
    speed_limit_factor: float = 1.0  # cruise speed / posted limit
    speed_gain_1ps: float = 0.6  # a_des = gain * (v_target - v)
    coast_band_mps2: float = 0.15  # decelerations this much beyond coasting need the brake; less: coast
    throttle_rate_1ps: float = 0.6  # pedal apply rate limit
    throttle_release_rate_1ps: float = 2.0  # pedal release rate limit
    brake_rate_paps: float = 3.0e6  # brake pressure build rate limit
    brake_release_rate_paps: float = 5.0e6  # brake release rate limit
    max_brake_pa: float = 8.0e6  # highest line pressure the driver produces
    pedal_time_constant_s: float = 0.15  # first-order smoothing of the foot
    foot_transfer_s: float = 0.3  # moving the foot from one pedal to the other
    stop_hold_pressure_pa: float = 1.2e6  # brake pressure while waiting at a stop
    standoff_m: float = 1.5  # front-bumper distance before the stop line when stopped
    start_wait_s: float = 2.0  # standing still with the brake pressed before the drive starts
    arm_stiffness_nmpr: float = 6.0  # K_arm, neuromuscular stiffness at the steering wheel
    arm_damping_nms: float = 0.8  # B_arm
    throttle_noise: float = 0.01  # RMS of the throttle noise at full effect (pedal fraction)
    brake_noise_pa: float = 2.0e4  # RMS of the brake-pressure noise at full effect
    torque_noise_nm: float = 0.10  # RMS of the steering-torque noise
    noise_bandwidth_hz: float = 2.0  # corner frequency of the first-order noise filter

    @classmethod
    def from_aggressiveness(cls, aggressiveness: float, name: str | None = None,
                            **overrides: float) -> DriverStyle:
        """A consistent style from one knob in [0, 1]: faster, harder, shorter preview as it grows."""
        a = float(aggressiveness)
        if not 0.0 <= a <= 1.0:
            raise ValueError(f"aggressiveness must be in [0, 1], got {a}")
        base = cls(
            name=name or f"aggr{a:.2f}",
            aggressiveness=a,
            preview_time_s=1.0 - 0.2 * a,
            reaction_delay_s=0.25 - 0.1 * a,
            lateral_accel_comfort_mps2=1.5 + 1.5 * a,
            decel_comfort_mps2=1.1 + 1.2 * a,
            accel_comfort_mps2=0.9 + 1.2 * a,
            speed_limit_factor=0.93 + 0.15 * a,
            speed_gain_1ps=0.45 + 0.35 * a,
            throttle_rate_1ps=0.35 + 0.6 * a,
            brake_rate_paps=2.0e6 + 3.0e6 * a,
            pedal_time_constant_s=0.2 - 0.1 * a,
            foot_transfer_s=0.35 - 0.15 * a,
        )
        return replace(base, **overrides).validated()

    @classmethod
    def preset(cls, name: str) -> DriverStyle:
        """'calm', 'normal' or 'sporty'."""
        knobs = {"calm": 0.15, "normal": 0.5, "sporty": 0.85}
        if name not in knobs:
            raise ValueError(f"unknown driver style {name!r}; expected one of {sorted(knobs)}")
        return cls.from_aggressiveness(knobs[name], name=name)

    def validated(self) -> DriverStyle:
        """Self, after range checks (raises ValueError naming the field)."""
        for k, v in asdict(self).items():
            if k == "name":
                continue
            if not (isinstance(v, float | int) and math.isfinite(v) and v >= 0):
                raise ValueError(f"driver style field {k} must be a finite number >= 0, got {v!r}")
        for k in ("preview_time_s", "min_lookahead_m", "lateral_accel_comfort_mps2", "decel_comfort_mps2",
                  "accel_comfort_mps2", "speed_limit_factor", "speed_gain_1ps", "throttle_rate_1ps",
                  "throttle_release_rate_1ps", "brake_rate_paps", "brake_release_rate_paps", "max_brake_pa",
                  "pedal_time_constant_s", "arm_stiffness_nmpr", "max_steer_rate_radps"):
            if getattr(self, k) <= 0:
                raise ValueError(f"driver style field {k} must be > 0")
        if self.preview_time_s < 2.5 * (self.reaction_delay_s + 0.1):
            # pure pursuit with delay and column lag oscillates at highway speed below this (found by sweep)
            raise ValueError(
                f"preview_time_s={self.preview_time_s} too short for "
                f"reaction_delay_s={self.reaction_delay_s}: "
                "need preview >= 2.5 * (reaction delay + 0.1 s) for a stable lane keeping"
            )
        return self

    def to_dict(self) -> dict[str, object]:
        """All fields as a plain dict (for metadata)."""
        return asdict(self)


def speed_profile(road: Road, style: DriverStyle) -> np.ndarray:
    """Highest speed the driver accepts at each road sample, before stops (vectorised).

    v_c = min(limit * factor, sqrt(a_lat / |k|)); then anticipation: v(s)^2 = min over s' >= s of
    v_c(s')^2 + 2 a_dec (s' - s), i.e. a reverse cumulative minimum of v_c^2 + 2 a_dec s'.
    """
    kappa = np.maximum(np.abs(road.curvature_1pm), 1e-9)
    v_c = np.minimum(road.speed_limit_mps * style.speed_limit_factor,
                     np.sqrt(style.lateral_accel_comfort_mps2 / kappa))
    q = v_c**2 + 2.0 * style.decel_comfort_mps2 * road.s_m
    q_min = np.minimum.accumulate(q[::-1])[::-1]
    return np.sqrt(np.maximum(q_min - 2.0 * style.decel_comfort_mps2 * road.s_m, 0.0))


def gauss_markov_noise(n: int, rms: float, bandwidth_hz: float, dt_s: float,
                       rng: np.random.Generator) -> np.ndarray:
    """n samples of stationary first-order low-pass Gaussian noise, scaled to an RMS of exactly `rms`.

    x_k = phi x_{k-1} + sqrt(1 - phi^2) e_k with phi = exp(-2 pi f_c dt), started in steady state.
    """
    if n <= 0 or rms == 0.0:
        return np.zeros(max(n, 0))
    from scipy.signal import lfilter  # here: scipy.signal is ~0.4 s of imports, only the noise needs it

    phi = math.exp(-2.0 * math.pi * bandwidth_hz * dt_s)
    e = rng.standard_normal(n)
    x = lfilter([math.sqrt(1.0 - phi * phi)], [1.0, -phi], e[1:], zi=[phi * e[0]])[0]
    x = np.concatenate([[e[0]], x])
    return x * (rms / math.sqrt(float(np.mean(x * x))))


def _pedal_follow(value: float, target: float, alpha: float, up: float, down: float,
                  release_below: float) -> float:
    """One step of the foot on a pedal: first-order lag to target, rate-limited, fully released near 0."""
    d = (target - value) * alpha
    d = up if d > up else (-down if d < -down else d)
    value += d
    return 0.0 if target == 0.0 and value < release_below else value


def noise_innovation_rms(rms: float, bandwidth_hz: float, period_s: float) -> float:
    """RMS of the part of a Gauss-Markov noise that its own past, sampled every period_s, cannot predict.

    rms * sqrt(1 - phi^2) with phi = exp(-2 pi f_c period). The irreducible error of a model of the
    controls lies between this (a model that could reconstruct the past noise from the inputs) and
    the noise RMS itself (a model that cannot).
    """
    return rms * math.sqrt(1.0 - math.exp(-4.0 * math.pi * bandwidth_hz * period_s))


class Driver:
    """The driver's state machine; `step` is called once per simulation step with plain floats.

    Outputs of `step`: (throttle, brake_pa, torque_nm) as applied, noise included; the applied noise
    of the last step is in `noise_throttle`, `noise_brake_pa`, `noise_torque_nm`.
    """

    def __init__(
        self,
        road: Road,
        style: DriverStyle,
        params: VehicleParams,
        dt_s: float,
        noise: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> None:
        self.st = style.validated()
        self.p = params
        self.dt = float(dt_s)
        self.ds = road.ds_m
        self.vprof = speed_profile(road, style).tolist()
        self.n_road = len(self.vprof)
        # stop targets: CG arc length where the front bumper is `standoff_m` before the line
        back = params.front_overhang_m + style.standoff_m + params.cg_to_front_m
        self.stop_target = [float(s) - back for s in road.stop_s_m] + [road.length_m - 10.0]
        self.stop_line = [float(s) for s in road.stop_s_m] + [math.inf]
        self.stop_wait = [float(d) for d in road.stop_duration_s] + [math.inf]
        self.next_stop = 0
        self.waiting_until = float(style.start_wait_s)  # start: standing with the brake pressed
        self.waiting = True
        self._served_pending = False  # the start is not a stop of the road
        self.stops_served: list[tuple[float, float]] = []  # (time stopped, arc length) per served stop
        self.stops_missed = 0
        self.noise_thr, self.noise_brk, self.noise_tq = (a.tolist() for a in noise)
        nd = int(round(style.reaction_delay_s / dt_s))
        self.nd = nd
        self.buf_theta = [0.0] * max(nd, 1)
        self.buf_acc = [-style.max_decel_mps2] * max(nd, 1)
        self.theta_des = 0.0
        self.thr = 0.0  # clean (noise-free) pedal commands
        self.brk = float(style.stop_hold_pressure_pa)
        self.foot = 1  # 0: on throttle, 1: on brake, 2: moving to throttle, 3: moving to brake
        self.transfer_left = 0.0
        self.noise_throttle = self.noise_brake_pa = self.noise_torque_nm = 0.0
        self.a_cmd = 0.0
        self.v_target = 0.0
        # constants of the internal models
        m = params.total_mass_kg
        self._meff = m + params.rotating_mass_kg
        self._k_aero = 0.5 * params.air_density_kgpm3 * params.drag_coefficient * params.frontal_area_m2
        self._f_roll = params.rolling_resistance * m * GRAVITY_MPS2
        self._drive_k = params.gear_ratio * params.driveline_efficiency / params.wheel_radius_m
        self._alpha = 1.0 - math.exp(-dt_s / style.pedal_time_constant_s)
        self._mf = m * params.cg_to_rear_m / params.wheelbase_m
        self._kus = params.understeer_gradient
        self._thr_up, self._thr_dn = style.throttle_rate_1ps * dt_s, style.throttle_release_rate_1ps * dt_s
        self._brk_up, self._brk_dn = style.brake_rate_paps * dt_s, style.brake_release_rate_paps * dt_s
        self._t_pred_lat = style.reaction_delay_s + 0.1  # + the arm/column response
        # anticipation of the longitudinal decisions: reaction, foot, pedal lag, caliper lag and half the
        # time the pressure for a comfortable stop takes to build at the pedal rate limit
        p_comfort = style.decel_comfort_mps2 * self._meff / params.brake_gain_n_per_pa
        self._t_pred_lon = (
            style.reaction_delay_s + style.pedal_time_constant_s + params.brake_lag_s + style.foot_transfer_s
            + 0.5 * p_comfort / style.brake_rate_paps
        )

    def step(self, k: int, t: float, veh: SimVehicle, s: float,
             tracker: RoadTracker) -> tuple[float, float, float]:
        """Decide and apply the controls for step k at time t from the vehicle state and road position."""
        st, p, dt = self.st, self.p, self.dt
        v = veh.vx
        L = p.wheelbase_m
        # ---------------- lateral decision: pure pursuit from the rear axle of the pose the driver
        # predicts for the moment the decision takes effect (internal model: constant speed and yaw rate)
        tp = self._t_pred_lat
        r = veh.r
        yaw_mid = veh.yaw + 0.5 * r * tp
        yaw = veh.yaw + r * tp
        c, sn = math.cos(yaw), math.sin(yaw)
        b = p.cg_to_rear_m
        xr = veh.x + v * tp * math.cos(yaw_mid) - b * c
        yr = veh.y + v * tp * math.sin(yaw_mid) - b * sn
        ld = st.preview_time_s * v
        if ld < st.min_lookahead_m:
            ld = st.min_lookahead_m
        xt, yt = tracker.point(s + v * tp - b + ld)
        dx, dy = xt - xr, yt - yr
        lx, ly = c * dx + sn * dy, -sn * dx + c * dy
        kap = 2.0 * ly / (lx * lx + ly * ly)
        delta = math.atan(L * kap) + self._kus * v * v * kap
        theta_new = delta * p.steering_ratio
        # ---------------- longitudinal decision: feedback on the target here, feedforward of the
        # deceleration the profile asks for where the car will be when the pedals have responded
        s_ant = s + v * self._t_pred_lon
        vprof, nr, ds = self.vprof, self.n_road - 2, self.ds
        i = min(max(int(s / ds), 0), nr)
        v_target = vprof[i]
        i = min(max(int(s_ant / ds), 0), nr)
        va, vb = vprof[i], vprof[i + 1]
        v_ant = va
        slope = (vb * vb - va * va) / (2.0 * ds)  # the profile's own deceleration (< 0 on a ramp)
        j = self.next_stop
        final = False
        if self.waiting:
            if t >= self.waiting_until:
                self.waiting = False
                if self._served_pending:
                    self.next_stop += 1
                    j += 1
                self._served_pending = True
        else:
            while (j < len(self.stop_line) - 1
                   and s + p.cg_to_front_m + p.front_overhang_m > self.stop_line[j] + 2.0):
                j += 1  # passed a line without stopping
                self.stops_missed += 1
            self.next_stop = j
            d_now = self.stop_target[j] - s
            d_ant = d_now - (s_ant - s)
            a_stop = st.decel_comfort_mps2
            v_stop = math.sqrt(2.0 * a_stop * d_now) if d_now > 0.0 else 0.0
            if v_stop < v_target:
                v_target = v_stop
            v_stop = math.sqrt(2.0 * a_stop * d_ant) if d_ant > 0.0 else 0.0
            final = False
            if v_stop < v_ant:
                v_ant = v_stop
                slope = -a_stop
                final = d_ant <= 0.0  # last metres: constant deceleration onto the target point
            if v < 0.5 and d_now < 3.0:  # (nearly) there: press the brake firmly and wait
                self.waiting = True
                self.waiting_until = t + self.stop_wait[j]
                self.stops_served.append((t, s))
        a_des = st.speed_gain_1ps * (v_target - v)
        if slope < 0.0 and v > v_ant - 1.0:
            a_des += slope
        if final:
            a_des = -v * v / (2.0 * max(d_now, 0.3))
        if a_des > st.accel_comfort_mps2:
            a_des = st.accel_comfort_mps2
        elif a_des < -st.max_decel_mps2:
            a_des = -st.max_decel_mps2
        if self.waiting:
            a_des = -st.max_decel_mps2
            v_target = 0.0
        self.v_target = v_target
        # ---------------- reaction delay of both decisions
        nd = self.nd
        if nd > 0:
            idx = k % nd
            theta_d = self.buf_theta[idx]
            self.buf_theta[idx] = theta_new
            a_d = self.buf_acc[idx]
            self.buf_acc[idx] = a_des
        else:
            theta_d, a_d = theta_new, a_des
        self.a_cmd = a_d
        # steering target: rate limit and lock
        step_max = st.max_steer_rate_radps * dt
        dth = theta_d - self.theta_des
        if dth > step_max:
            dth = step_max
        elif dth < -step_max:
            dth = -step_max
        th_des = self.theta_des + dth
        lim = p.max_steering_wheel_angle_rad
        th_des = lim if th_des > lim else (-lim if th_des < -lim else th_des)
        self.theta_des = th_des
        # ---------------- arms: internal-model hold torque + impedance around the target angle
        d_des = th_des / p.steering_ratio
        kappa_ss = d_des / (L + self._kus * v * v)
        ka = (p.assist_gain_highway
              + (p.assist_gain_park - p.assist_gain_highway) / (1.0 + (v / p.assist_speed_mps) ** 2))
        t_hold = (p.trail_m * self._mf * v * v * kappa_ss / p.steering_ratio
                  + p.centring_stiffness_nmpr * th_des) / (1.0 + ka)
        tq_clean = t_hold + st.arm_stiffness_nmpr * (th_des - veh.theta) - st.arm_damping_nms * veh.theta_dot
        n_tq = self.noise_tq[k]
        # ---------------- pedals: inverse model -> wanted pedal -> one foot -> smoothing and rate limits
        f_res = self._k_aero * v * v + self._f_roll
        f_zero = zero_pedal_torque_nm(p, v) * self._drive_k
        f_need = self._meff * a_d + f_res  # wheel force that gives a_d
        f_req = f_need - f_zero  # extra force beyond what the released pedals give
        if self.waiting:
            want, thr_t, brk_t = 1, 0.0, st.stop_hold_pressure_pa
        elif f_req > 0.0:
            # invert the pedal map: F = thr F_av + (1 - min(thr / blend, 1)) F_zero
            f_av = max_motor_torque_nm(p, v) * self._drive_k
            pb = p.pedal_blend
            thr_t = f_req / (f_av - f_zero / pb) if f_av - f_zero / pb > 0 else 1.0
            if thr_t > pb:
                thr_t = f_need / f_av if f_av > 0 else 1.0
            want, thr_t, brk_t = 0, min(thr_t, 1.0), 0.0
        elif f_req < -self._meff * st.coast_band_mps2:
            want, thr_t = 1, 0.0
            brk_t = min(-f_req / p.brake_gain_n_per_pa, st.max_brake_pa)
        else:
            want, thr_t, brk_t = -1, 0.0, 0.0  # coast: feet off both pedals
        foot = self.foot
        if foot < 2:  # on a pedal: the other one stays released; wanting it means releasing this one first
            if foot == 0:
                brk_t = 0.0
            else:
                thr_t = 0.0
            if want == 1 - foot:
                thr_t = brk_t = 0.0
                if (self.thr if foot == 0 else self.brk) == 0.0:
                    foot, self.transfer_left = 3 - foot, st.foot_transfer_s
        else:
            thr_t = brk_t = 0.0
            self.transfer_left -= dt
            if self.transfer_left <= 0.0:
                foot = 0 if foot == 2 else 1
        self.foot = foot
        thr = self.thr = _pedal_follow(self.thr, thr_t, self._alpha, self._thr_up, self._thr_dn, 0.002)
        brk = self.brk = _pedal_follow(self.brk, brk_t, self._alpha, self._brk_up, self._brk_dn, 5.0e3)
        # ---------------- noise (pedal noise scales with travel; record what is actually applied)
        g = thr / THROTTLE_NOISE_FULL
        thr_app = thr + (g if g < 1.0 else 1.0) * self.noise_thr[k]
        thr_app = 0.0 if thr_app < 0.0 else (1.0 if thr_app > 1.0 else thr_app)
        g = brk / BRAKE_NOISE_FULL_PA
        brk_app = brk + (g if g < 1.0 else 1.0) * self.noise_brk[k]
        if brk_app < 0.0:
            brk_app = 0.0
        tq_app = tq_clean + n_tq
        self.noise_throttle = thr_app - thr
        self.noise_brake_pa = brk_app - brk
        self.noise_torque_nm = n_tq
        return thr_app, brk_app, tq_app
