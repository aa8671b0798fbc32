"""The KIA Soul EV model against physics solved independently here (force balances, bicycle geometry)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from pipeline.sim.vehicle import GRAVITY_MPS2, SimVehicle, VehicleParams, wheel_speeds

DT = 0.01


def _circle_fit(x: np.ndarray, y: np.ndarray) -> float:
    """Radius of the least-squares circle through the points (Kasa fit)."""
    a = np.column_stack([x, y, np.ones_like(x)])
    c = np.linalg.lstsq(a, x * x + y * y, rcond=None)[0]
    return math.sqrt(c[2] + 0.25 * (c[0] ** 2 + c[1] ** 2))


def _drive_at(veh: SimVehicle, v_set: float, swa: float, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Hold speed with a pedal P controller (test-side, not the driver) at a fixed steering-wheel angle."""
    xs, ys = [], []
    n = int(seconds / DT)
    for k in range(n):
        thr = min(max(0.05 + 0.5 * (v_set - veh.vx), 0.0), 1.0)
        veh.step_angle(thr, 0.0, swa, DT)
        if k > n // 2:
            xs.append(veh.x)
            ys.append(veh.y)
    return np.array(xs), np.array(ys)


@pytest.mark.parametrize(
    ("pedal", "overrides"),
    [(0.15, {}), (0.4, {}), (0.25, {"drag_coefficient": 0.30, "mass_kg": 1800.0, "frontal_area_m2": 2.6})],
)
def test_constant_pedal_reaches_the_force_balance_terminal_speed(pedal: float, overrides: dict) -> None:
    p = VehicleParams.from_dict(overrides)
    rho, cd, area = p.air_density_kgpm3, p.drag_coefficient, p.frontal_area_m2
    m, crr, r_w, g_r, eta = (p.total_mass_kg, p.rolling_resistance, p.wheel_radius_m, p.gear_ratio,
                             p.driveline_efficiency)

    def net_force(v: float) -> float:  # traction (pedal share of min(T_peak, P / omega)) minus resistances
        omega = v * g_r / r_w
        torque = min(p.motor_torque_nm, p.motor_power_w / omega)
        return pedal * torque * g_r * eta / r_w - 0.5 * rho * cd * area * v * v - crr * m * GRAVITY_MPS2

    v_term = brentq(net_force, 1.0, 80.0)
    assert v_term < 0.97 * p.top_speed_mps  # inside the un-faded part of the motor map
    veh = SimVehicle(p, speed_mps=0.7 * v_term)
    for _ in range(int(450 / DT)):
        veh.step_angle(pedal, 0.0, 0.0, DT)
    assert veh.vx == pytest.approx(v_term, rel=2e-3)
    assert abs(veh.ax) < 1e-3


def test_creep_speed_balances_creep_torque_and_resistance() -> None:
    p = VehicleParams()
    k = p.gear_ratio * p.driveline_efficiency / p.wheel_radius_m
    c_aero = 0.5 * p.air_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2

    def net(v: float) -> float:
        return (p.creep_torque_nm * (1 - v / p.creep_speed_mps) * k
                - p.rolling_resistance * p.total_mass_kg * GRAVITY_MPS2 - c_aero * v * v)

    v_creep = brentq(net, 0.0, p.creep_speed_mps)
    veh = SimVehicle(p)
    for _ in range(int(150 / DT)):  # time constant ~11 s
        veh.step_angle(0.0, 0.0, 0.0, DT)
    assert veh.vx == pytest.approx(v_creep, rel=1e-3)
    # a held brake keeps the car at rest against creep and never rolls it backwards
    veh = SimVehicle(p)
    veh.p_brake = 1.0e6  # parked with the brake applied
    for _ in range(int(10 / DT)):
        veh.step_angle(0.0, 1.0e6, 0.0, DT)
        assert veh.vx >= 0.0
    assert veh.vx == 0.0 and veh.x == 0.0


def test_braking_at_constant_pressure_stops_within_the_modelled_distance() -> None:
    p = VehicleParams.from_dict({"coast_regen_torque_nm": 0.0, "creep_torque_nm": 0.0})
    v0, pressure = 20.0, 3.0e6
    m_eff = p.total_mass_kg + p.rotating_mass_kg
    a_brake = p.brake_gain_n_per_pa * pressure / m_eff  # modelled brake deceleration
    a_res_max = (0.5 * p.air_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2 * v0**2
                 + p.rolling_resistance * p.total_mass_kg * GRAVITY_MPS2) / m_eff
    veh = SimVehicle(p, speed_mps=v0)
    t, decel_mid = 0.0, None
    while veh.vx > 0.0:
        veh.step_angle(0.0, pressure, 0.0, DT)
        t += DT
        if decel_mid is None and t >= 1.5:  # lag settled (12 time constants): brake + drag + rolling only
            v = veh.vx
            res = 0.5 * p.air_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2 * v * v
            res += p.rolling_resistance * p.total_mass_kg * GRAVITY_MPS2
            decel_mid = (-veh.ax, a_brake + res / m_eff)
        assert t < 30.0
    dist = veh.x
    assert decel_mid is not None and decel_mid[0] == pytest.approx(decel_mid[1], rel=2e-3)
    assert v0**2 / (2 * (a_brake + a_res_max)) < dist <= v0**2 / (2 * a_brake) + v0 * p.brake_lag_s
    assert veh.vx == 0.0


def test_braking_is_capped_by_tyre_road_friction() -> None:
    p = VehicleParams()
    veh = SimVehicle(p, speed_mps=25.0)
    peak = 0.0
    for _ in range(int(1.0 / DT)):
        veh.step_angle(0.0, 3.0e7, 0.0, DT)  # 300 bar: far above the friction limit
        peak = max(peak, -veh.ax)
    f_max = p.tyre_road_friction * p.total_mass_kg * GRAVITY_MPS2
    drag = 0.5 * p.air_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2 * 25.0**2
    assert peak <= (f_max + drag + p.rolling_resistance * p.total_mass_kg * GRAVITY_MPS2) / (
        p.total_mass_kg + p.rotating_mass_kg) + 1e-9


def test_low_speed_turn_has_the_kinematic_radius() -> None:
    p = VehicleParams()
    delta = 0.3
    veh = SimVehicle(p)
    x, y = _drive_at(veh, 2.0, delta * p.steering_ratio, 40.0)
    # kinematic bicycle: rear axle on R = L / tan(delta); the CG sits b ahead of it, on R_cg = hypot(R, b)
    r_rear = p.wheelbase_m / math.tan(delta)
    assert _circle_fit(x, y) == pytest.approx(math.hypot(r_rear, p.cg_to_rear_m), rel=2e-3)


@pytest.mark.parametrize(("speed", "delta"), [(12.0, 0.03), (20.0, 0.012), (26.0, 0.008)])
def test_steady_turn_at_speed_follows_the_understeer_gradient(speed: float, delta: float) -> None:
    p = VehicleParams()
    m, L = p.total_mass_kg, p.wheelbase_m
    a = p.cg_to_front_axle_m
    b = L - a
    k_us = m * (b / p.cornering_stiffness_front_npr - a / p.cornering_stiffness_rear_npr) / L  # rad/(m/s^2)
    veh = SimVehicle(p, speed_mps=speed)
    x, y = _drive_at(veh, speed, delta * p.steering_ratio, 60.0)
    v = veh.speed_mps
    r_expected = (L + k_us * v * v) / delta  # delta = L / R + K_us * v^2 / R (small angles)
    assert _circle_fit(x, y) == pytest.approx(r_expected, rel=1e-2)
    assert veh.ay == pytest.approx(v * v / r_expected, rel=1.5e-2)
    assert k_us > 0  # the car understeers: at speed the radius exceeds the kinematic one
    assert _circle_fit(x, y) > 1.1 * L / delta


def test_wheel_speeds_match_the_motion_of_each_wheel_centre() -> None:
    p = VehicleParams()
    veh = SimVehicle(p, speed_mps=8.0)
    swa = 0.08 * p.steering_ratio
    states = []
    for _ in range(int(30 / DT)):
        thr = min(max(0.05 + 0.5 * (8.0 - veh.vx), 0.0), 1.0)
        veh.step_angle(thr, 0.0, swa, DT)
        states.append((veh.x, veh.y, veh.yaw, veh.vx, veh.vy, veh.r))
    s = np.array(states[-200:])
    x, y, yaw, vx, vy, r = s.T
    delta = swa / p.steering_ratio
    fl, fr, rl, rr = wheel_speeds(p, vx, vy, r, delta)
    a, b = p.cg_to_front_axle_m, p.wheelbase_m - p.cg_to_front_axle_m
    # independent: differentiate each wheel centre's world position, project on its rolling direction
    for (px, py, steer), ws in zip(
        [(a, p.track_front_m / 2, delta), (a, -p.track_front_m / 2, delta),
         (-b, p.track_rear_m / 2, 0.0), (-b, -p.track_rear_m / 2, 0.0)],
        (fl, fr, rl, rr),
        strict=True,
    ):
        wx = x + px * np.cos(yaw) - py * np.sin(yaw)
        wy = y + px * np.sin(yaw) + py * np.cos(yaw)
        vwx, vwy = np.gradient(wx, DT), np.gradient(wy, DT)
        hx, hy = np.cos(yaw + steer), np.sin(yaw + steer)
        rolling = (vwx * hx + vwy * hy)[5:-5]
        assert np.allclose(rolling, ws[5:-5], rtol=0, atol=2e-3)
    # left turn: the right wheels roll faster by yaw rate x track
    assert np.all(rr - rl == pytest.approx(r * p.track_rear_m))
    assert np.all(fr > fl) and np.all(rr > rl)


def test_column_torque_balances_assist_self_aligning_moment_and_centring() -> None:
    p = VehicleParams()
    v_set, torque = 15.0, 1.5
    veh = SimVehicle(p, speed_mps=v_set)
    for _ in range(int(20 / DT)):
        thr = min(max(0.05 + 0.5 * (v_set - veh.vx), 0.0), 1.0)
        veh.step(thr, 0.0, torque, DT)
    assert abs(veh.theta_dot) < 1e-4 and veh.theta > 0  # positive torque steers left and settles
    v = veh.vx
    delta = veh.theta / p.steering_ratio
    # steady state: front axle carries b/L of the lateral force m*a_y;
    # moment trail*F_yf reaches the wheel / ratio
    f_yf = p.total_mass_kg * (p.wheelbase_m - p.cg_to_front_axle_m) / p.wheelbase_m * veh.ay / math.cos(delta)
    assist_gain = (p.assist_gain_highway
                   + (p.assist_gain_park - p.assist_gain_highway) / (1 + (v / p.assist_speed_mps) ** 2))
    resisting = p.trail_m * f_yf / p.steering_ratio + p.centring_stiffness_nmpr * veh.theta
    assert (1 + assist_gain) * torque == pytest.approx(resisting, rel=1e-2)


def test_parking_steering_is_heavy_and_speed_makes_it_light() -> None:
    # the same driver torque turns the wheel far more slowly at rest (tyre scrub) than while rolling
    p = VehicleParams()
    rates = []
    for v in (0.0, 6.0):
        veh = SimVehicle(p, speed_mps=v)
        for _ in range(int(0.3 / DT)):
            veh.step(0.0 if v == 0 else 0.05, 1e6 if v == 0 else 0.0, 2.0, DT)
        rates.append(veh.theta_dot)
    assert 0 < rates[0] < 0.5 * rates[1]


def test_vehicle_constants_from_dict_and_yaml_spellings() -> None:
    p = VehicleParams.from_dict({
        "mass_kg": 1600, "motor_peak_power_w": 80000.0, "final_drive_ratio": 8.0,
        "brake_decel_per_pa": 1.0e-6, "max_brake_decel_mps2": 9.0, "max_steering_wheel_angle_rad": 8.22,
        "cg_height_m": 0.55,
    })
    assert p.mass_kg == 1600.0 and p.motor_power_w == 80000.0 and p.gear_ratio == 8.0
    assert p.brake_gain_n_per_pa == pytest.approx(1.0e-6 * (1600.0 + p.rotating_mass_kg))
    assert p.tyre_road_friction * GRAVITY_MPS2 == pytest.approx(9.0)
    assert p.max_road_wheel_angle_rad == pytest.approx(8.22 / 13.7)
    assert p.ignored_constants == ("cg_height_m",)
    with pytest.raises(ValueError, match="unknown vehicle constant"):
        VehicleParams.from_dict({"mass_kgg": 1500})
    with pytest.raises(ValueError, match="wheelbase_m must be > 0"):
        VehicleParams.from_dict({"wheelbase_m": -1})
    with pytest.raises(ValueError, match="must be a number"):
        VehicleParams.from_dict({"mass_kg": "heavy"})
    with pytest.raises(ValueError, match="disagrees"):
        VehicleParams.from_dict({"max_steering_wheel_angle_rad": 8.0, "max_road_wheel_angle_rad": 0.3})
