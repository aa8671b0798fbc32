"""KIA Soul EV (PS, 2015-2019) vehicle model: e-motor, friction brakes, bicycle chassis, EPS column.

Longitudinal: a front-wheel-drive e-motor whose torque is the pedal fraction of the available torque
(min of peak torque and power / speed), zero-pedal creep and lift-off regeneration, aerodynamic drag,
rolling resistance, rotating-mass inertia; friction brakes whose force is proportional to the line
pressure through a first-order lag, capped by tyre-road friction (ABS). No reverse gear: resistive
forces stop the car but never push it backwards. Road is flat.

Lateral: a dynamic single-track (bicycle) model with linear tyres, F_y = C * alpha, kept exactly linear
up to 70 % of the friction limit and saturating smoothly above (never reached in normal driving).
Below `kin_speed_lo_mps` the kinematic bicycle is used (the dynamic model is singular at standstill);
between `kin_speed_lo_mps` and `kin_speed_hi_mps` the two are blended linearly in speed.
Steady state of the linear model: delta = L / R + K_us * a_y with understeer gradient
K_us = m * (b / C_f - a / C_r) / L  [rad / (m/s^2)]  (a, b: CG to front / rear axle).

Steering (column-type EPS, 'C-MDPS' on this car): the driver's torque T_d and the assist motor drive
the column (steering-wheel angle theta, ISO: positive = left):
    J * theta'' = (1 + K_a(v)) * T_d - T_align - T_centre - B * theta' - T_fric(theta') - T_scrub(v, theta')
with
    K_a(v)     = K_hw + (K_park - K_hw) / (1 + (v / v_a)^2)      boost gain (assist clipped at assist_max_nm)
    T_align    = trail * F_yf / i_s                                tyre self-aligning moment at the column
    T_centre   = k_c * theta                                       caster/kingpin jacking (returns to centre)
    T_fric     = T_f * tanh(theta' / w_f)                          column/rack Coulomb friction, smoothed
    T_scrub    = T_s * exp(-v / v_s) * tanh(theta' / w_s)          tyre scrub when steering at (near) rest
i_s is the steering ratio. Hence the driver's column torque depends on the steering angle (centring,
and through the front lateral force the self-aligning moment), the steering rate (damping, friction,
scrub), the speed (assist gain, scrub fade, tyre forces) and the self-aligning moment itself.
Damping-like terms are integrated implicitly so the column stays stable at dt = 0.01 s.

Every constant of VehicleParams says where it comes from: 'spec' = Kia's published specification,
'derived' = computed from spec values, 'assumed' = a typical value for this class of car.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

GRAVITY_MPS2 = 9.80665  # standard gravity

# yaml spellings (dbc/<vehicle>.yaml `constants:`) of VehicleParams fields
CONSTANT_ALIASES = {
    "motor_peak_power_w": "motor_power_w",
    "motor_peak_torque_nm": "motor_torque_nm",
    "final_drive_ratio": "gear_ratio",
    "max_speed_mps": "top_speed_mps",
}
# yaml constants converted into fields: brake_decel_per_pa [m/s^2 per Pa] -> brake_gain_n_per_pa (x mass incl.
# rotating mass); max_brake_decel_mps2 -> tyre_road_friction (/ g); max_steering_wheel_angle_rad ->
# max_road_wheel_angle_rad (/ steering ratio, must agree with it when both are given)
CONVERTED_CONSTANTS = frozenset({"brake_decel_per_pa", "max_brake_decel_mps2",
                                 "max_steering_wheel_angle_rad"})
# yaml constants that describe the car but that this model does not use (recorded in ignored_constants):
# no load transfer (cg height), the rolling radius is used (unloaded radius), the EPS column model makes its
# own steering lag, steering rate is a driver property, and lift-off regen models D mode, not B mode.
INFORMATIONAL_CONSTANTS = frozenset({
    "cg_height_m", "tyre_radius_unloaded_m", "steering_delay_s", "max_steering_wheel_rate_radps",
    "max_regen_decel_mps2",
})


@dataclass(frozen=True)
class VehicleParams:
    """Every constant of the KIA Soul EV model, SI units; override any of them with `from_dict`."""

    # ---- mass and geometry
    mass_kg: float = 1565.0  # spec + assumed: 1,490 kg curb (Kia Soul EV spec sheet) + 75 kg driver (EU mass
    #   in running order); same value and meaning as dbc/kia_soul_ev/vehicle.yaml `mass_kg`
    payload_kg: float = 0.0  # assumed: extra load (sensors, computer); set it for the instrumented testbed
    wheelbase_m: float = 2.57  # spec: 2,570 mm
    cg_to_front_axle_m: float = 1.23  # assumed (as dbc/kia_soul_ev/vehicle.yaml): 48 % of the wheelbase,
    #   ~52/48 split
    track_front_m: float = 1.576  # spec: Soul (PS) front track, 16-inch wheels, 1,576 mm
    track_rear_m: float = 1.588  # spec: Soul (PS) rear track, 1,588 mm
    front_overhang_m: float = 0.84  # derived/assumed: (length 4,140 - wheelbase 2,570) mm split 0.84/0.73 m
    yaw_dynamic_index: float = 1.0  # assumed: I_z = index * m * a * b (index ~1 for passenger cars)
    yaw_inertia_kgm2: float = 0.0  # 0 = derive from yaw_dynamic_index; > 0 overrides
    # ---- wheels and driveline
    wheel_radius_m: float = 0.317  # derived: 205/60R16 unloaded 0.3262 m (203.2 + 0.6*205 mm) x ~0.97 rolling
    gear_ratio: float = 8.206  # spec: single-speed reduction gear of the Soul EV, 8.206:1
    driveline_efficiency: float = 0.97  # assumed: single-stage reduction gear + half-shafts
    rotating_mass_kg: float = 60.0  # assumed: 4 wheels x 0.9 kg m^2 / r^2 + rotor 0.035 kg m^2 x (G/r)^2
    # ---- e-motor (torque at the motor shaft)
    motor_power_w: float = 81_400.0  # spec: 81.4 kW permanent-magnet synchronous motor
    motor_torque_nm: float = 285.0  # spec: 285 N m peak torque
    top_speed_mps: float = 145.0 / 3.6  # spec: 145 km/h, electronically limited (drive torque fades to 0)
    creep_torque_nm: float = 12.0  # assumed: EV creep emulation at zero pedal, ~1 m/s on the flat
    creep_speed_mps: float = 2.0  # assumed: creep torque fades linearly to 0 at this speed
    coast_regen_torque_nm: float = 15.0  # assumed: mild lift-off regeneration in D (~0.2 m/s^2)
    regen_fade_mps: tuple[float, float] = (2.0, 4.0)  # assumed: lift-off regen ramps in between these speeds
    pedal_blend: float = 0.05  # assumed: below this pedal fraction the zero-pedal creep/regen blends out
    # ---- resistances
    drag_coefficient: float = 0.35  # spec: Kia quotes Cd 0.35 for the Soul EV
    frontal_area_m2: float = 2.45  # assumed: width 1.80 m x height 1.60 m x 0.85 fill factor
    air_density_kgpm3: float = 1.204  # air at 20 degC, sea level
    rolling_resistance: float = 0.010  # assumed: low-rolling-resistance EV tyres (typ. 0.008-0.012)
    # ---- brakes
    brake_gain_n_per_pa: float = 1.05e-6 * 1625.0  # assumed: 0.105 m/s^2 per bar (1 g at ~93 bar, typical
    #   C-segment brake) for 1,565 kg + 60 kg rotating-equivalent mass; yaml `brake_decel_per_pa`
    #   converts to it
    brake_lag_s: float = 0.12  # assumed: first-order lag of caliper force behind line pressure
    tyre_road_friction: float = 9.5 / GRAVITY_MPS2  # assumed: dry asphalt with ABS, 9.5 m/s^2
    #   (yaml max_brake_decel_mps2)
    # ---- tyres (per axle, both wheels together)
    cornering_stiffness_front_npr: float = 80_000.0  # assumed: 2 x 40 kN/rad incl. steering compliance
    cornering_stiffness_rear_npr: float = 110_000.0  # assumed: 2 x 55 kN/rad; with the above K_us ~ 1.9 deg/g
    #   (passenger cars: 1-4 deg/g, Gillespie, Fundamentals of Vehicle Dynamics, ch. 6)
    tyre_linear_fraction: float = 0.7  # tyres exactly linear up to this fraction of mu * F_z
    kin_speed_lo_mps: float = 3.0  # kinematic bicycle below this speed
    kin_speed_hi_mps: float = 5.0  # dynamic bicycle above; linear blend in between
    # ---- steering
    steering_ratio: float = 13.7  # openpilot's Kia Soul EV value (as dbc/kia_soul_ev/vehicle.yaml), ~13.7:1
    max_road_wheel_angle_rad: float = 0.6115  # derived: 10.6 m turning circle -> ~35 deg mean lock (yaml)
    column_inertia_kgm2: float = 0.10  # assumed: wheel + column + EPS motor/worm reflected to the wheel
    column_damping_nms: float = 0.25  # assumed: viscous damping of column, rack and EPS damping control
    column_friction_nm: float = 0.3  # assumed: Coulomb friction of column and rack, at the wheel
    column_friction_width_radps: float = 0.05  # assumed: tanh smoothing of the friction
    centring_stiffness_nmpr: float = 0.3  # assumed: caster/kingpin jacking torque at the wheel per rad
    trail_m: float = 0.045  # assumed: pneumatic (~0.025 m) + mechanical caster trail (~0.02 m)
    scrub_torque_nm: float = 25.0  # assumed: standstill tyre scrub at the wheel (before assist)
    scrub_speed_mps: float = 1.0  # assumed: scrub torque decays as exp(-v / this)
    scrub_width_radps: float = 0.1  # assumed: tanh smoothing of the scrub torque in the steering rate
    assist_gain_park: float = 6.0  # assumed: EPS boost gain at standstill (assist = gain x driver torque)
    assist_gain_highway: float = 1.5  # assumed: EPS boost gain at high speed
    assist_speed_mps: float = 8.0  # assumed: speed where the boost gain is half-way
    assist_max_nm: float = 50.0  # assumed: assist torque limit at the steering wheel

    # ---- derived quantities
    ignored_constants: tuple[str, ...] = ()  # keys `from_dict` accepted but this model does not use

    @property
    def total_mass_kg(self) -> float:
        """Mass of car + driver + payload."""
        return self.mass_kg + self.payload_kg

    @property
    def cg_to_front_m(self) -> float:
        """Distance a from the centre of gravity to the front axle."""
        return self.cg_to_front_axle_m

    @property
    def cg_to_rear_m(self) -> float:
        """Distance b from the centre of gravity to the rear axle."""
        return self.wheelbase_m - self.cg_to_front_axle_m

    @property
    def yaw_inertia(self) -> float:
        """Yaw moment of inertia I_z [kg m^2]."""
        if self.yaw_inertia_kgm2 > 0:
            return self.yaw_inertia_kgm2
        return self.yaw_dynamic_index * self.total_mass_kg * self.cg_to_front_m * self.cg_to_rear_m

    @property
    def understeer_gradient(self) -> float:
        """K_us [rad / (m/s^2)] of the linear bicycle model."""
        m, a, b = self.total_mass_kg, self.cg_to_front_m, self.cg_to_rear_m
        return (m * (b / self.cornering_stiffness_front_npr - a / self.cornering_stiffness_rear_npr)
                / self.wheelbase_m)

    @property
    def max_steering_wheel_angle_rad(self) -> float:
        """Steering-wheel angle at the road-wheel lock."""
        return self.max_road_wheel_angle_rad * self.steering_ratio

    @classmethod
    def from_dict(cls, overrides: Mapping[str, object] | None, *,
                  ignore_unknown: bool = False) -> VehicleParams:
        """Defaults with `overrides` applied; accepts dbc/<vehicle>.yaml `constants:` as they are.

        Keys are field names, or the yaml spellings in CONSTANT_ALIASES / CONVERTED_CONSTANTS; keys that
        describe the car but that this model does not use (INFORMATIONAL_CONSTANTS) are recorded in
        `ignored_constants`. Any other key raises ValueError unless `ignore_unknown`.
        """
        base = cls()
        if not overrides:
            return base
        known = {f.name for f in fields(cls)} - {"ignored_constants"}
        vals: dict[str, object] = {}
        converted: dict[str, float] = {}
        ignored: list[str] = []
        unknown: list[str] = []
        for key, v in overrides.items():
            name = CONSTANT_ALIASES.get(key, key)
            if name == "regen_fade_mps":
                try:
                    lo, hi = (float(x) for x in v)  # type: ignore[union-attr]
                except (TypeError, ValueError):
                    raise ValueError(f"vehicle constant {key!r} must be a pair of numbers, "
                                     f"got {v!r}") from None
                vals[name] = (lo, hi)
                continue
            if name not in known and name not in CONVERTED_CONSTANTS:
                (ignored if name in INFORMATIONAL_CONSTANTS else unknown).append(key)
                continue
            try:
                num = float(v)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise ValueError(f"vehicle constant {key!r} must be a number, got {v!r}") from None
            if not math.isfinite(num):
                raise ValueError(f"vehicle constant {key!r} must be finite, got {v!r}")
            if name in CONVERTED_CONSTANTS:
                converted[name] = num
            else:
                vals[name] = num
        if unknown and not ignore_unknown:
            raise ValueError(
                f"unknown vehicle constant(s) {sorted(unknown)}; "
                f"known: {sorted(known | set(CONSTANT_ALIASES))}"
            )
        p = replace(base, **vals)
        if "brake_decel_per_pa" in converted:  # deceleration per Pa -> force per Pa for this car's masses
            vals["brake_gain_n_per_pa"] = (converted["brake_decel_per_pa"]
                                           * (p.total_mass_kg + p.rotating_mass_kg))
        if "max_brake_decel_mps2" in converted:
            vals["tyre_road_friction"] = converted["max_brake_decel_mps2"] / GRAVITY_MPS2
        if "max_steering_wheel_angle_rad" in converted:
            lock = converted["max_steering_wheel_angle_rad"] / p.steering_ratio
            if ("max_road_wheel_angle_rad" in vals
                    and abs(lock - float(vals["max_road_wheel_angle_rad"])) > 0.01 * lock):
                raise ValueError(
                    f"max_steering_wheel_angle_rad / steering_ratio = {lock:.4f} rad disagrees with "
                    f"max_road_wheel_angle_rad = {vals['max_road_wheel_angle_rad']}"
                )
            vals.setdefault("max_road_wheel_angle_rad", lock)
        vals["ignored_constants"] = tuple(sorted(ignored + (unknown if ignore_unknown else [])))
        return replace(base, **vals).validated()

    @classmethod
    def from_yaml(cls, path: str | os.PathLike[str], *, ignore_unknown: bool = False) -> VehicleParams:
        """Defaults overridden by the `constants:` mapping of a vehicle file (dbc/<vehicle>.yaml)."""
        import yaml

        with open(path, encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
        consts = doc.get("constants") if isinstance(doc, dict) else None
        if not isinstance(consts, dict):
            raise ValueError(f"{path}: no `constants:` mapping")
        try:
            return cls.from_dict(consts, ignore_unknown=ignore_unknown)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def validated(self) -> VehicleParams:
        """Self, after checking physical plausibility (raises ValueError naming the constant)."""
        positive = [
            "mass_kg", "wheelbase_m", "wheel_radius_m", "gear_ratio", "motor_power_w", "motor_torque_nm",
            "top_speed_mps", "drag_coefficient", "frontal_area_m2", "air_density_kgpm3",
            "brake_gain_n_per_pa", "brake_lag_s", "tyre_road_friction", "cornering_stiffness_front_npr",
            "cornering_stiffness_rear_npr", "steering_ratio", "max_road_wheel_angle_rad",
            "column_inertia_kgm2", "track_front_m", "track_rear_m",
            "assist_speed_mps", "creep_speed_mps", "scrub_speed_mps",
        ]
        for k in positive:
            if not getattr(self, k) > 0:
                raise ValueError(f"vehicle constant {k} must be > 0, got {getattr(self, k)}")
        if not 0.0 < self.cg_to_front_axle_m < self.wheelbase_m:
            raise ValueError(f"cg_to_front_axle_m must be in (0, wheelbase_m), got {self.cg_to_front_axle_m}")
        if not 0.0 < self.driveline_efficiency <= 1.0:
            raise ValueError(f"driveline_efficiency must be in (0, 1], got {self.driveline_efficiency}")
        if not 0.0 <= self.rolling_resistance < 0.1:
            raise ValueError(f"rolling_resistance must be in [0, 0.1), got {self.rolling_resistance}")
        if not 0.0 < self.kin_speed_lo_mps < self.kin_speed_hi_mps:
            raise ValueError("need 0 < kin_speed_lo_mps < kin_speed_hi_mps")
        if not self.regen_fade_mps[0] < self.regen_fade_mps[1]:
            raise ValueError("regen_fade_mps must be (low, high) with low < high")
        if not 0.0 < self.tyre_linear_fraction < 1.0:
            raise ValueError("tyre_linear_fraction must be in (0, 1)")
        return self

    def to_dict(self) -> dict[str, object]:
        """All constants as a plain dict (for metadata)."""
        return asdict(self)


def cg_to_rear_m(result: Any) -> float:
    """Distance from the centre of gravity (the truth pose) back to the rear axle (the camera's reference)
    of a simulated drive (a SimResult: its meta["vehicle"] holds the VehicleParams.to_dict() driven)."""
    v = result.meta["vehicle"]
    return float(v["wheelbase_m"]) - float(v["cg_to_front_axle_m"])


def max_motor_torque_nm(p: VehicleParams, speed_mps: float) -> float:
    """Available motor-shaft torque at a speed: min(peak torque, power / shaft speed), faded at top speed."""
    omega = max(speed_mps, 0.0) * p.gear_ratio / p.wheel_radius_m
    t = p.motor_torque_nm if omega * p.motor_torque_nm <= p.motor_power_w else p.motor_power_w / omega
    fade = (p.top_speed_mps - speed_mps) / (0.03 * p.top_speed_mps)
    return t * min(max(fade, 0.0), 1.0)


def zero_pedal_torque_nm(p: VehicleParams, speed_mps: float) -> float:
    """Motor torque with the pedal released: creep at walking pace, lift-off regeneration above."""
    v = max(speed_mps, 0.0)
    creep = p.creep_torque_nm * max(1.0 - v / p.creep_speed_mps, 0.0)
    lo, hi = p.regen_fade_mps
    regen = p.coast_regen_torque_nm * min(max((v - lo) / (hi - lo), 0.0), 1.0)
    return creep - regen


def steady_state_column_torque_nm(p: VehicleParams, speed_mps: float, road_wheel_angle_rad: float) -> float:
    """Driver torque holding a steady turn at this speed and road-wheel angle (linear model, no friction)."""
    v = max(speed_mps, 0.0)
    kappa = road_wheel_angle_rad / (p.wheelbase_m + p.understeer_gradient * v * v)
    f_yf = p.total_mass_kg * p.cg_to_rear_m / p.wheelbase_m * v * v * kappa
    ka = (p.assist_gain_highway
          + (p.assist_gain_park - p.assist_gain_highway) / (1.0 + (v / p.assist_speed_mps) ** 2))
    hold = (p.trail_m * f_yf / p.steering_ratio
            + p.centring_stiffness_nmpr * road_wheel_angle_rad * p.steering_ratio)
    return hold / (1.0 + ka)


class SimVehicle:
    """Mutable state of one car plus the integrator; plain floats for speed (one step ~ a few microseconds).

    State: x, y (CG, m), yaw (rad, continuous), vx, vy (body frame, m/s), r (yaw rate, rad/s),
    theta / theta_dot (steering-wheel angle / rate), p_brake (effective brake pressure after the lag).
    After each step: ax, ay (body-frame CG acceleration an IMU would read), motor_torque, f_yf, f_brake.
    """

    __slots__ = (
        "p", "x", "y", "yaw", "vx", "vy", "r", "theta", "theta_dot", "p_brake",
        "ax", "ay", "motor_torque", "f_yf", "f_yr", "f_brake", "assist_torque",
        "_m", "_meff", "_iz", "_a", "_b", "_L", "_cf", "_cr", "_fzf_mu", "_fzr_mu", "_lin", "_k_aero",
        "_f_roll", "_f_brake_max", "_drive_k", "_ratio", "_theta_max", "_vlo", "_vhi", "_kus",
    )

    def __init__(
        self,
        params: VehicleParams | None = None,
        *,
        x_m: float = 0.0,
        y_m: float = 0.0,
        yaw_rad: float = 0.0,
        speed_mps: float = 0.0,
        steering_wheel_angle_rad: float = 0.0,
    ) -> None:
        p = (params or VehicleParams()).validated()
        self.p = p
        self.x, self.y, self.yaw = float(x_m), float(y_m), float(yaw_rad)
        self.vx, self.vy, self.r = max(float(speed_mps), 0.0), 0.0, 0.0
        self.theta, self.theta_dot, self.p_brake = float(steering_wheel_angle_rad), 0.0, 0.0
        self.ax = self.ay = self.motor_torque = 0.0
        self.f_yf = self.f_yr = self.f_brake = self.assist_torque = 0.0
        m = p.total_mass_kg
        self._m, self._meff, self._iz = m, m + p.rotating_mass_kg, p.yaw_inertia
        self._a, self._b, self._L = p.cg_to_front_m, p.cg_to_rear_m, p.wheelbase_m
        self._cf, self._cr = p.cornering_stiffness_front_npr, p.cornering_stiffness_rear_npr
        mu = p.tyre_road_friction
        self._fzf_mu = mu * m * GRAVITY_MPS2 * self._b / self._L
        self._fzr_mu = mu * m * GRAVITY_MPS2 * self._a / self._L
        self._lin = p.tyre_linear_fraction
        self._k_aero = 0.5 * p.air_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2
        self._f_roll = p.rolling_resistance * m * GRAVITY_MPS2
        self._f_brake_max = mu * m * GRAVITY_MPS2
        self._drive_k = p.gear_ratio * p.driveline_efficiency / p.wheel_radius_m
        self._ratio = p.steering_ratio
        self._theta_max = p.max_steering_wheel_angle_rad
        self._vlo, self._vhi = p.kin_speed_lo_mps, p.kin_speed_hi_mps
        self._kus = p.understeer_gradient
        if self.vx > self._vlo:  # start in the kinematic steady state of the initial steering angle
            self.r = self.vx * math.tan(self.theta / self._ratio) / self._L

    @property
    def speed_mps(self) -> float:
        """Speed over ground of the CG."""
        return math.hypot(self.vx, self.vy)

    @property
    def road_wheel_angle_rad(self) -> float:
        """Mean front road-wheel angle (steering-wheel angle / steering ratio)."""
        return self.theta / self._ratio

    def assist_gain(self, speed_mps: float) -> float:
        """EPS boost gain K_a(v)."""
        p = self.p
        return p.assist_gain_highway + (p.assist_gain_park - p.assist_gain_highway) / (
            1.0 + (speed_mps / p.assist_speed_mps) ** 2
        )

    def _tyre(self, f_lin: float, f_max: float) -> float:
        """Linear tyre force, exactly linear up to `_lin` * f_max, then saturating smoothly to f_max."""
        x0 = self._lin * f_max
        af = abs(f_lin)
        if af <= x0:
            return f_lin
        span = f_max - x0
        out = x0 + span * math.tanh((af - x0) / span)
        return out if f_lin > 0 else -out

    def step(self, throttle: float, brake_pressure_pa: float, steering_torque_nm: float, dt: float) -> None:
        """Advance dt with the driver's pedal fraction, brake line pressure and column torque."""
        p = self.p
        v = self.vx
        # --- steering column (theta'' from driver + assist against aligning, centring, damping, friction)
        ka = p.assist_gain_highway + (p.assist_gain_park - p.assist_gain_highway) / (
            1.0 + (v / p.assist_speed_mps) ** 2
        )
        assist = ka * steering_torque_nm
        if assist > p.assist_max_nm:
            assist = p.assist_max_nm
        elif assist < -p.assist_max_nm:
            assist = -p.assist_max_nm
        self.assist_torque = assist
        td = self.theta_dot
        t_align = p.trail_m * self.f_yf / self._ratio
        t_ext = steering_torque_nm + assist - t_align - p.centring_stiffness_nmpr * self.theta
        # friction and scrub as velocity-dependent damping B(theta_dot) * theta_dot, integrated implicitly
        atd = abs(td)
        w_f = p.column_friction_width_radps
        b_f = p.column_friction_nm / w_f if atd < 1e-9 else p.column_friction_nm * math.tanh(atd / w_f) / atd
        t_s = p.scrub_torque_nm * math.exp(-v / p.scrub_speed_mps)
        w_s = p.scrub_width_radps
        b_s = t_s / w_s if atd < 1e-9 else t_s * math.tanh(atd / w_s) / atd
        b_tot = p.column_damping_nms + b_f + b_s
        j = p.column_inertia_kgm2
        td = (td + dt * t_ext / j) / (1.0 + dt * b_tot / j)
        th = self.theta + dt * td
        if th > self._theta_max:  # steering rack end stop
            th, td = self._theta_max, 0.0
        elif th < -self._theta_max:
            th, td = -self._theta_max, 0.0
        self.theta, self.theta_dot = th, td
        self._chassis(throttle, brake_pressure_pa, dt)

    def step_angle(self, throttle: float, brake_pressure_pa: float, steering_wheel_angle_rad: float,
                   dt: float) -> None:
        """Advance dt with the steering-wheel angle imposed (open-loop tests, kinematic steering robot)."""
        th = min(max(steering_wheel_angle_rad, -self._theta_max), self._theta_max)
        self.theta_dot = (th - self.theta) / dt
        self.theta = th
        self._chassis(throttle, brake_pressure_pa, dt)

    def _chassis(self, throttle: float, brake_cmd_pa: float, dt: float) -> None:
        p = self.p
        vx, vy, r = self.vx, self.vy, self.r
        delta = self.theta / self._ratio
        # --- e-motor torque: pedal share of the available torque plus blended-out zero-pedal torque
        thr = 0.0 if throttle < 0.0 else (1.0 if throttle > 1.0 else throttle)
        t_zero = zero_pedal_torque_nm(p, vx)
        blend = thr / p.pedal_blend
        if blend > 1.0:
            blend = 1.0
        t_m = thr * max_motor_torque_nm(p, vx) + (1.0 - blend) * t_zero
        self.motor_torque = t_m
        f_drive = t_m * self._drive_k
        # --- brakes: caliper force follows line pressure with a first-order lag (exact discretisation)
        pb = self.p_brake
        cmd = brake_cmd_pa if brake_cmd_pa > 0.0 else 0.0
        pb += (cmd - pb) * (1.0 - math.exp(-dt / p.brake_lag_s))
        if pb < 1.0 and cmd == 0.0:
            pb = 0.0  # released: no sub-pascal tail (and no denormals)
        self.p_brake = pb
        f_brake = p.brake_gain_n_per_pa * pb
        f_cap = self._f_brake_max + (f_drive if f_drive < 0.0 else 0.0)  # ABS: friction + regen <= mu m g
        if f_brake > f_cap:
            f_brake = f_cap
        self.f_brake = f_brake
        f_aero = self._k_aero * vx * vx
        # --- lateral: dynamic bicycle, kinematic at low speed, blended in between
        L, a, b = self._L, self._a, self._b
        tan_d = math.tan(delta)
        cos_d = math.cos(delta)
        if vx > self._vlo:
            af = delta - (vy + a * r) / vx
            ar = -(vy - b * r) / vx
            fyf = self._tyre(self._cf * af, self._fzf_mu)
            fyr = self._tyre(self._cr * ar, self._fzr_mu)
            vy_d = vy + dt * ((fyf * cos_d + fyr) / self._m - vx * r)
            r_d = r + dt * (a * fyf * cos_d - b * fyr) / self._iz
        else:
            fyf = fyr = vy_d = r_d = 0.0
        # longitudinal: driving force minus resistances; resistive forces cannot reverse the car
        f_res = f_brake + self._f_roll
        f_lat_drag = fyf * math.sin(delta)
        if vx <= 0.0 and f_drive <= f_res:
            vx_new = 0.0
        else:
            vx_new = vx + dt * ((f_drive - f_res - f_aero - f_lat_drag) / self._meff + vy * r)
            if vx_new < 0.0:
                vx_new = 0.0
        # kinematic targets (CG-referenced: beta = atan(b tan(delta) / L), r = vx tan(delta) / L)
        if vx_new < self._vhi:
            vy_k = vx_new * b * tan_d / L
            r_k = vx_new * tan_d / L
            fyf_k = self._m * (b / L) * vx_new * r_k / cos_d
            if vx > self._vlo:
                w = (vx - self._vlo) / (self._vhi - self._vlo)
                vy_new = w * vy_d + (1.0 - w) * vy_k
                r_new = w * r_d + (1.0 - w) * r_k
                fyf = w * fyf + (1.0 - w) * fyf_k
                fyr = w * fyr + (1.0 - w) * self._m * (a / L) * vx_new * r_k
            else:
                vy_new, r_new, fyf = vy_k, r_k, fyf_k
                fyr = self._m * (a / L) * vx_new * r_k
        else:
            vy_new, r_new = vy_d, r_d
        self.f_yf, self.f_yr = fyf, fyr
        # body-frame CG acceleration (what an IMU at the CG reads), consistent with the state update
        self.ax = (vx_new - vx) / dt - vy * r
        self.ay = (vy_new - vy) / dt + r * vx
        # --- pose (semi-implicit: new velocities)
        yaw = self.yaw
        c, s = math.cos(yaw), math.sin(yaw)
        self.x += dt * (vx_new * c - vy_new * s)
        self.y += dt * (vx_new * s + vy_new * c)
        self.yaw = yaw + dt * r_new
        self.vx, self.vy, self.r = vx_new, vy_new, r_new

    def wheel_speeds_mps(self) -> tuple[float, float, float, float]:
        """Ground speed at each wheel centre along its rolling direction: FL, FR, RL, RR (no slip)."""
        return wheel_speeds(self.p, self.vx, self.vy, self.r, self.theta / self._ratio)


def wheel_speeds(
    p: VehicleParams,
    vx: np.ndarray | float,
    vy: np.ndarray | float,
    r: np.ndarray | float,
    delta: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Wheel rolling speeds FL, FR, RL, RR from body velocities, yaw rate and road-wheel angle.

    Works on floats or numpy arrays. A wheel at body position (px, py) moves at (vx - r*py, vy + r*px);
    rear wheels roll along the body x axis, front wheels along their steered direction (both front
    wheels use the mean angle). In a left turn (r > 0) the right wheels are faster by r * track.
    """
    a = p.cg_to_front_m
    hf, hr = 0.5 * p.track_front_m, 0.5 * p.track_rear_m
    c, s = np.cos(delta), np.sin(delta)
    fl = (vx - r * hf) * c + (vy + r * a) * s
    fr = (vx + r * hf) * c + (vy + r * a) * s
    rl = vx - r * hr
    rr = vx + r * hr
    return fl, fr, rl, rr
