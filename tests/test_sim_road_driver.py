"""Generated roads (geometry, limits, stops, scenarios) and the simulated driver in closed loop."""

from __future__ import annotations

import io
import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view
from scipy.spatial import cKDTree

from pipeline.sim.driver import DriverStyle
from pipeline.sim.road import SCENARIOS, generate_road, with_stops
from pipeline.sim.simulate import simulate_drive
from pipeline.sim.vehicle import VehicleParams


@pytest.fixture(scope="module")
def roads():
    return {"train": generate_road("train"), "test": generate_road("test"), "mixed": generate_road("mixed")}


@pytest.fixture(scope="module")
def urban_drive():
    road = generate_road("train", length_m=1600.0)
    return simulate_drive(road, None, "normal", duration_s=None, seed=3)


@pytest.fixture(scope="module")
def suburban_drive():
    road = generate_road("test", seed=11, length_m=2500.0)
    return simulate_drive(road, None, "sporty", duration_s=None, seed=4)


# ---------------------------------------------------------------------------------------------- roads


@pytest.mark.parametrize("scenario", ["train", "test", "mixed"])
def test_road_geometry_is_a_consistent_curvature_continuous_centre_line(roads, scenario: str) -> None:
    r = roads[scenario]
    cfg = SCENARIOS[scenario]
    ds = r.ds_m
    assert np.allclose(np.diff(r.s_m), ds)
    chord = np.hypot(np.diff(r.x_m), np.diff(r.y_m))
    assert np.allclose(chord, ds, atol=1e-4)  # samples ds apart along the curve
    # heading is the integral of curvature (exact trapezoid where curvature is linear between samples,
    # off by at most |slope change| * ds / 8 where a clothoid starts or ends between two samples)
    sharpest = 2.0 / (cfg.radius_m[0] * cfg.transition_m[0])
    err = np.abs(np.diff(r.heading_rad) / ds - 0.5 * (r.curvature_1pm[1:] + r.curvature_1pm[:-1]))
    assert np.median(err) < 1e-12 and np.max(err) <= sharpest * ds / 4
    # each chord points along the mean heading over its interval, h_i + ds (k_i / 3 + k_(i+1) / 6)
    k = r.curvature_1pm
    err = np.abs(np.arctan2(np.diff(r.y_m), np.diff(r.x_m))
                 - (r.heading_rad[:-1] + ds * (k[:-1] / 3 + k[1:] / 6)))
    assert np.median(err) < 1e-9 and np.max(err) < 1e-3
    # curvature is continuous (clothoids, no jumps) and within the configured radii
    assert np.max(np.abs(np.diff(r.curvature_1pm))) / ds <= sharpest + 1e-9
    assert np.max(np.abs(r.curvature_1pm)) <= 1.0 / cfg.radius_m[0] + 1e-12
    assert np.abs(r.curvature_1pm).max() > 0.5 / cfg.radius_m[1]  # it does bend
    # never crosses or comes close to itself: x grows strictly, far-apart stretches stay apart
    assert np.all(np.diff(r.x_m) > 0)
    assert np.max(np.abs(r.heading_rad)) <= math.radians(cfg.max_heading_deg) + 1e-9
    pairs = cKDTree(np.column_stack([r.x_m, r.y_m])).query_pairs(8.0, output_type="ndarray")
    assert np.all(np.abs(r.s_m[pairs[:, 0]] - r.s_m[pairs[:, 1]]) < 20.0)
    # sections: the kinds the brief asks for, limits and widths from the configured sets
    kinds = {s[0] for s in r.sections}
    assert {"straight", "curve", "s_bend"} <= kinds
    assert set(np.round(np.unique(r.speed_limit_mps) * 3.6, 6)) <= set(cfg.speed_limits_kmh)
    assert set(np.unique(r.lane_width_m)) <= set(cfg.lane_width_m)
    assert r.length_m >= cfg.length_m - 1.0


@pytest.mark.parametrize("scenario", ["train", "test", "mixed"])
def test_stops_sit_on_straights_with_durations_of_their_kind(roads, scenario: str) -> None:
    r, cfg = roads[scenario], SCENARIOS[scenario]
    assert len(r.stop_s_m) >= 3
    assert np.all(np.diff(r.stop_s_m) >= 120.0)
    for s, dur, kind in zip(r.stop_s_m, r.stop_duration_s, r.stop_kind, strict=True):
        near = np.abs(r.s_m - s) <= 5.0
        assert np.all(r.curvature_1pm[near] == 0.0)
        lo, hi = cfg.sign_stop_s if kind == "sign" else cfg.light_stop_s
        assert lo <= dur <= hi


def test_projection_and_lookahead_recover_known_offsets(roads) -> None:
    r = roads["train"]
    rng = np.random.default_rng(0)
    s = rng.uniform(5.0, r.length_m - 5.0, 500)
    off = rng.uniform(-1.5, 1.5, 500)
    p = r.at(s)
    nx, ny = -np.sin(p["heading_rad"]), np.cos(p["heading_rad"])  # left normal
    pr = r.project(p["x_m"] + off * nx, p["y_m"] + off * ny)
    assert np.allclose(pr["s_m"], s, atol=0.02)
    assert np.allclose(pr["lateral_error_m"], off, atol=0.005)
    yaw = p["heading_rad"] + 0.1
    assert np.allclose(r.heading_error(p["x_m"], p["y_m"], yaw), 0.1, atol=1e-3)
    lx, ly = r.lookahead(s, 12.5)
    q = r.at(s + 12.5)
    assert np.allclose(lx, q["x_m"]) and np.allclose(ly, q["y_m"])


def test_scenarios_and_seeds_do_not_share_road_geometry(roads) -> None:
    tr, te = roads["train"], roads["test"]
    assert tr.seed != te.seed
    # every curved 100 m stretch of the test road differs from every stretch of the train road (either mirror)
    a = sliding_window_view(tr.curvature_1pm[::4], 50)
    b = sliding_window_view(te.curvature_1pm[::4], 50)[::5]
    b = b[np.sqrt((b**2).mean(axis=1)) > 1.0 / 1000.0]
    assert len(b) > 20
    best = np.full(len(b), np.inf)
    for sign in (1.0, -1.0):
        for i in range(0, len(b), 40):
            d = np.sqrt(((b[i:i + 40, None, :] - sign * a[None, :, :]) ** 2).mean(axis=2)).min(axis=1)
            best[i:i + 40] = np.minimum(best[i:i + 40], d)
    assert np.min(best / np.sqrt((b**2).mean(axis=1))) > 0.01
    # and the scenarios differ in kind: urban corners are much tighter than suburban ones
    curv = [np.abs(r.curvature_1pm[np.abs(r.curvature_1pm) > 0]) for r in (tr, te)]
    assert np.median(curv[0]) > 2.0 * np.median(curv[1])
    assert np.mean(tr.speed_limit_mps) < np.mean(te.speed_limit_mps)
    # another seed of the same scenario is another road; the same seed is the same road
    other = generate_road("train", seed=7, length_m=2000.0)
    again = generate_road("train", length_m=2000.0)
    short = generate_road("train", length_m=2000.0)
    assert np.array_equal(again.x_m, short.x_m) and np.array_equal(again.stop_s_m, short.stop_s_m)
    n = min(len(other.s_m), len(short.s_m))
    assert not np.allclose(other.curvature_1pm[:n], short.curvature_1pm[:n])


def test_road_inputs_are_checked() -> None:
    with pytest.raises(ValueError, match="unknown road scenario"):
        generate_road("highway")
    with pytest.raises(ValueError, match="too short"):
        generate_road("train", length_m=100.0)
    r = generate_road("test", length_m=1000.0)
    with pytest.raises(ValueError, match="increasing"):
        with_stops(r, np.array([500.0, 400.0]), np.array([5.0, 5.0]))


# ---------------------------------------------------------------------------------------------- driver


@pytest.mark.parametrize("which", ["urban_drive", "suburban_drive"])
def test_driver_keeps_the_lane_and_never_uses_both_pedals(request, which: str) -> None:
    res = request.getfixturevalue(which)
    df = res.truth
    e = df["lateral_error_m"].to_numpy()
    assert np.max(np.abs(e)) < 0.5
    assert np.sqrt(np.mean(e**2)) < 0.15
    thr, brk = df["throttle"].to_numpy(), df["brake_pressure_pa"].to_numpy()
    assert np.all((thr >= 0) & (thr <= 1) & (brk >= 0))
    assert not np.any((thr > 0) & (brk > 0))
    assert thr.max() > 0.1 and brk.max() > 5e5  # it does drive and brake
    assert res.meta["end_reached"] and res.meta["stops_missed"] == 0
    assert res.meta["stops_served"] == len(res.road.stop_s_m) + 1  # every stop line, then the road's end


@pytest.mark.parametrize("which", ["urban_drive", "suburban_drive"])
def test_driver_speed_respects_limits_curves_and_stop_lines(request, which: str) -> None:
    res = request.getfixturevalue(which)
    df, road = res.truth, res.road
    style = DriverStyle(**{k: v for k, v in res.meta["style"].items()})
    params = VehicleParams()
    v = df["speed_mps"].to_numpy()
    assert np.all(v <= df["speed_limit_mps"].to_numpy() * style.speed_limit_factor + 0.6)
    moving = v > 5.0
    assert np.max(np.abs(df["ay_mps2"].to_numpy()[moving])) < 1.3 * style.lateral_accel_comfort_mps2
    # at each stop line: the car waits at rest at least the stop's duration, front bumper before the line
    front = df["s_m"].to_numpy() + params.cg_to_front_m + params.front_overhang_m
    waiting = df["stopped_at_stop"].to_numpy()
    dt = res.meta["dt_s"]
    for s_line, dur in zip(road.stop_s_m, road.stop_duration_s, strict=True):
        here = waiting & (np.abs(front - s_line) < 8.0)
        assert here.sum() * dt >= dur - 2 * dt
        assert np.all(front[here] <= s_line)
        assert np.median(v[here]) == 0.0
    assert np.all(front <= road.length_m)


def _pedal_rates(clean: np.ndarray, dt: float) -> tuple[float, float]:
    d = np.diff(clean) / dt
    return float(d.max()), float(-d.min())


def test_recorded_noise_is_the_injected_noise_and_its_rms_is_exact() -> None:
    road = generate_road("train", length_m=1200.0)
    style = DriverStyle.preset("normal")
    res = simulate_drive(road, None, style, duration_s=90.0, seed=5)
    df, dt = res.truth, res.meta["dt_s"]
    cols = {"throttle": "throttle_noise", "brake_pressure_pa": "brake_pressure_noise_pa",
            "steering_torque_nm": "steering_torque_noise_nm"}
    for out, col in cols.items():
        n = df[col].to_numpy()
        assert res.noise_rms[out] == pytest.approx(float(np.sqrt(np.mean(n**2))), rel=1e-12)
        assert res.noise_rms[out] > 0
    # steering noise is never clipped: its RMS is exactly the style's; pedal noise only acts while pressed
    assert res.noise_rms["steering_torque_nm"] == pytest.approx(style.torque_noise_nm, rel=1e-9)
    assert res.noise_rms["throttle"] < style.throttle_noise
    assert np.all(df.filter(df["throttle"] == 0)["throttle_noise"].to_numpy() <= 0)
    # the noise-free command (applied - noise) obeys the driver's pedal rate limits; the applied one does not
    thr_clean = (df["throttle"] - df["throttle_noise"]).to_numpy()
    brk_clean = (df["brake_pressure_pa"] - df["brake_pressure_noise_pa"]).to_numpy()
    up, down = _pedal_rates(thr_clean, dt)
    assert up <= style.throttle_rate_1ps + 1e-9 and down <= style.throttle_release_rate_1ps + 1e-9
    up, down = _pedal_rates(brk_clean, dt)
    assert up <= style.brake_rate_paps * (1 + 1e-9) and down <= style.brake_release_rate_paps * (1 + 1e-9)
    assert _pedal_rates(df["throttle"].to_numpy(), dt)[0] > 2 * style.throttle_rate_1ps
    # it is the advertised first-order Gauss-Markov process: lag-1 autocorrelation phi = exp(-2 pi f_c dt)
    n = df["steering_torque_noise_nm"].to_numpy()
    phi = math.exp(-2 * math.pi * style.noise_bandwidth_hz * dt)
    assert np.corrcoef(n[1:], n[:-1])[0, 1] == pytest.approx(phi, abs=5e-3)
    assert res.meta["noise_model"]["phi"] == pytest.approx(phi)
    # a noise-free driver records zeros and the applied commands then obey the rate limits themselves
    quiet = replace(style, throttle_noise=0.0, brake_noise_pa=0.0, torque_noise_nm=0.0)
    q = simulate_drive(road, None, quiet, duration_s=30.0, seed=5)
    assert q.noise_rms == {"throttle": 0.0, "brake_pressure_pa": 0.0, "steering_torque_nm": 0.0}
    assert _pedal_rates(q.truth["throttle"].to_numpy(), dt)[0] <= style.throttle_rate_1ps + 1e-9


def test_same_seed_same_bytes_other_seed_other_drive() -> None:
    road = generate_road("test", length_m=1000.0)

    def parquet_bytes(res) -> bytes:
        buf = io.BytesIO()
        res.truth.write_parquet(buf)
        return buf.getvalue()

    a = simulate_drive(road, None, "calm", duration_s=40.0, seed=9, start_epoch_ns=1_700_000_000_000_000_000)
    b = simulate_drive(road, None, "calm", duration_s=40.0, seed=9, start_epoch_ns=1_700_000_000_000_000_000)
    c = simulate_drive(road, None, "calm", duration_s=40.0, seed=10, start_epoch_ns=1_700_000_000_000_000_000)
    assert parquet_bytes(a) == parquet_bytes(b)
    assert a.meta == b.meta and a.noise_rms == b.noise_rms
    assert not a.truth["steering_torque_nm"].equals(c.truth["steering_torque_nm"])
    # time columns: 100 Hz, int64 UTC ns from the given start, exactly duration / dt rows
    t_ns = a.truth["t_ns"].to_numpy()
    assert a.truth["t_ns"].dtype.is_integer() and len(t_ns) == 4000
    assert t_ns[0] == 1_700_000_000_000_000_000 and np.all(np.diff(t_ns) == 10_000_000)
    assert np.allclose(a.truth["t_s"].to_numpy(), (t_ns - t_ns[0]) / 1e9)


def test_truth_columns_are_physically_consistent(urban_drive) -> None:
    df = urban_drive.truth
    dt = urban_drive.meta["dt_s"]
    p = VehicleParams()
    x, y = df["x_m"].to_numpy(), df["y_m"].to_numpy()
    v = df["speed_mps"].to_numpy()
    # speed is the rate of change of position; yaw rate the rate of change of yaw
    step = np.hypot(np.diff(x), np.diff(y)) / dt
    assert np.allclose(step[1:], 0.5 * (v[1:-1] + v[2:]), atol=0.02)
    yaw = np.unwrap(df["yaw_rad"].to_numpy())
    assert np.allclose(np.diff(yaw) / dt, df["yaw_rate_radps"].to_numpy()[1:], atol=1e-9)
    # wheel speeds average to the body speed; ISO signs: turning left -> positive angle, right wheels faster
    ws = df.select(["wheel_speed_fl_mps", "wheel_speed_fr_mps", "wheel_speed_rl_mps", "wheel_speed_rr_mps"])
    assert np.allclose(ws.to_numpy()[:, 2:].mean(axis=1), df["vx_mps"].to_numpy(), atol=1e-12)
    left = df.filter((df["yaw_rate_radps"] > 0.05) & (df["speed_mps"] > 3))
    assert len(left) > 100
    assert np.all((left["wheel_speed_rr_mps"] > left["wheel_speed_rl_mps"]).to_numpy())
    assert np.all((left["steering_wheel_angle_rad"] > 0).to_numpy())
    assert np.allclose(df["road_wheel_angle_rad"], df["steering_wheel_angle_rad"] / p.steering_ratio)
    # steering torque turns the wheel the same way in the mean: left turns need left (positive) torque
    assert np.mean(left["steering_torque_nm"].to_numpy()) > 0.3
