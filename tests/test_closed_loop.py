"""Closed-loop driving (pipeline.evaluate.closed_loop) on a short simulated route: a stiff PP+PID and MPC+PID
complete it close to the human's path, a controller with its steering torque sign flipped leaves the lane
and says where, the human reference has zero cross-track error against itself, runs are deterministic for
a seed, the pedal-switch count matches a hand count, and the N2C adapter maps outputs by name."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.control.pairs import make_tracker
from pipeline.control.pid import PIDGains
from pipeline.evaluate.closed_loop import (
    DEFAULT_TRACKER_PARAMS,
    METRIC_NAMES,
    ActuatorScale,
    NNPedals,
    PIDPedals,
    closed_loop_metrics,
    drive_closed_loop,
    human_result,
    model_key,
    pedal_switches,
    plot_paths,
    reference_route,
    route_from_truth,
    run_all,
)
from pipeline.sim.road import generate_road
from pipeline.sim.simulate import simulate_drive
from pipeline.sim.vehicle import VehicleParams
from pipeline.vehicle.signal_map import load_vehicle

ROOT = Path(__file__).resolve().parents[1]
KIA_TEST = ROOT / "data/sim/kia/test_01"
# Hand-set stiff gains (the gains tune_gains fits open loop on the smoke drives are too soft to hold the
# lane in closed loop, which is a finding of the evaluation, not a property of the loop under test).
STIFF = {"longitudinal": PIDGains(0.3, 0.05, 0.0), "lateral": PIDGains(1.0, 0.3, 0.05)}


@pytest.fixture(scope="module")
def route():
    """A 25 s human drive on the first 150 m of a 500 m urban road (a straight, then a bend)."""
    road = generate_road("train", length_m=500.0)
    params = VehicleParams.from_dict(load_vehicle(ROOT / "dbc/kia_soul_ev").constants, ignore_unknown=True)
    sim = simulate_drive(road, params, "normal", duration_s=25.0, seed=3)
    return route_from_truth(sim.truth, name="short", road=road, vehicle=params,
                            scale=ActuatorScale.from_vehicle_map(ROOT / "dbc/kia_soul_ev"))


class FlippedTorque(PIDPedals):
    """A broken controller: the PIDs with the steering torque's sign flipped (positive feedback)."""

    def step(self, v_cmd_mps, steer_cmd_rad, speed_mps, steer_rad, dt_s):
        thr, brk, tq = super().step(v_cmd_mps, steer_cmd_rad, speed_mps, steer_rad, dt_s)
        return thr, brk, -tq


def _drive(route, tracker="pp", controller=None, **kw):
    trk = make_tracker(tracker, route.geometry, DEFAULT_TRACKER_PARAMS[tracker])
    return drive_closed_loop(route, tracker=trk, controller=controller or PIDPedals(STIFF), **kw)


def test_actuator_scale_is_the_vehicle_maps_normalisation():
    scale = ActuatorScale.from_vehicle_map(ROOT / "dbc/kia_soul_ev")
    assert scale.to_physical(0.25, 1.0, -1.0) == pytest.approx((0.25, 1.5e7, -8.0))
    thr, brk, tq = scale.to_normalised(0.25, 3.0e6, 2.0)
    assert (float(thr), float(brk), float(tq)) == pytest.approx((0.25, 0.2, 0.25))


@pytest.mark.parametrize("tracker", ["pp", "mpc"])
def test_stiff_pid_completes_close_to_the_human_path(route, tracker):
    res = _drive(route, tracker)
    m = closed_loop_metrics(res, route)
    assert res.completed and res.fail_reason == "" and m["completed"] == 1.0
    assert m["fail_s_m"] is None and m["fail_t_s"] is None
    assert m["distance_m"] > route.length_m - 6.0  # completed within the look-ahead (4 m) + 1 m
    assert m["cross_track_rms_m"] < (0.4 if tracker == "pp" else 0.1)  # PP cuts the bend (4 m + v x 1 s)
    assert m["cross_track_max_m"] < (0.8 if tracker == "pp" else 0.2)
    assert m["lane_offset_max_m"] < 1.0
    assert m["speed_error_rms_mps"] < 1.0
    assert set(m) == set(METRIC_NAMES)
    assert all(math.isfinite(v) for k, v in m.items() if k not in ("fail_s_m", "fail_t_s"))


def test_flipped_torque_leaves_the_lane_and_says_where(route):
    res = _drive(route, controller=FlippedTorque(STIFF))
    m = closed_loop_metrics(res, route)
    assert not res.completed and res.fail_reason == "lane_departure" and m["completed"] == 0.0
    assert 0.0 < m["fail_s_m"] < route.length_m and m["fail_s_m"] == pytest.approx(res.s_m[-1], abs=0.5)
    assert 0.0 < m["fail_t_s"] < 25.0
    half = 0.5 * float(route.road.lane_width_m[0])  # the car fails within the first section's lane
    assert abs(res.lane_offset_m[-1]) > half - 0.2 and m["lane_offset_max_m"] <= half


def test_fail_offset_and_timeout(route):
    res = _drive(route, fail_offset_m=0.05)  # PP cuts the bend by more than 5 cm
    assert res.fail_reason == "lane_departure"
    short = _drive(route, max_time_s=3.0)
    assert short.fail_reason == "timeout" and short.fail_t_s == pytest.approx(3.0)
    assert closed_loop_metrics(short, route)["fail_s_m"] == pytest.approx(short.fail_s_m)


def test_the_human_reference_has_no_cross_track_error(route):
    m = closed_loop_metrics(human_result(route), route)
    assert m["cross_track_rms_m"] < 1e-9 and m["cross_track_max_m"] < 1e-9
    assert m["speed_error_rms_mps"] < 0.02
    assert m["completed"] == 1.0 and m["duration_s"] == pytest.approx(25.0)
    # the lane offset is the simulator's own lateral error of the human, at the same rows
    assert m["lane_offset_max_m"] < 0.3


def test_deterministic_for_a_seed(route):
    noise = {"throttle": 0.01, "brake": 0.002, "torque": 0.01}
    a = closed_loop_metrics(_drive(route, seed=5, noise_rms=noise), route)
    b = closed_loop_metrics(_drive(route, seed=5, noise_rms=noise), route)
    c = closed_loop_metrics(_drive(route, seed=6, noise_rms=noise), route)
    assert a == b
    assert a["cross_track_rms_m"] != c["cross_track_rms_m"]


def test_pedal_switches_hand_count():
    # throttle, coast, brake (1), brake held, throttle (2), both pressed -> the larger, brake (3),
    # tiny values below the threshold are coasting, throttle (4)
    thr = [0.2, 0.3, 0.0, 0.0, 0.0, 0.4, 0.1, 0.05, 0.005, 0.2]
    brk = [0.0, 0.0, 0.0, 0.1, 0.2, 0.0, 0.3, 0.0, 0.005, 0.0]
    assert pedal_switches(thr, brk, threshold=0.01) == 4
    assert pedal_switches([0.0] * 5, [0.0] * 5) == 0
    assert pedal_switches([0.1, 0.0, 0.1], [0.0, 0.0, 0.0]) == 0


class _StubN2C:
    """Stands in for N2CController: records its inputs, answers in a non-default target order."""

    inputs = ["speed_mps", "steer_rad"]
    targets = ["torque", "throttle", "brake"]

    def __init__(self):
        self.calls: list[dict] = []

    def reset(self):
        self.calls.clear()

    def step(self, **named):
        self.calls.append(named)
        return (0.1, 0.2, 0.3)


def test_nn_pedals_feed_the_commands_and_map_outputs_by_name(monkeypatch):
    import pipeline.control.n2c_controller as n2c

    monkeypatch.setattr(n2c, "N2CController", _StubN2C)
    stub = _StubN2C()
    ctrl = NNPedals(stub)
    assert ctrl.step(5.0, 0.3, 4.0, 0.1, 0.02) == (0.2, 0.3, 0.1)
    assert stub.calls == [{"speed_mps": 5.0, "steer_rad": 0.3}]  # the commands, not the measured state


def test_run_all_keys_and_plot(route, tmp_path):
    gains = {"pp": STIFF, "mpc": STIFF}
    out = run_all(route, gains=gains, pairs=("pp_pid",), max_time_s=30.0)
    assert set(out.results) == {"human.reference", "pid.pp_pid"}
    assert out.metrics["human.reference.cross_track_rms_m"] < 1e-9
    assert out.metrics["pid.pp_pid.completed"] == 1.0
    assert {k.rsplit(".", 1)[1] for k in out.metrics} == set(METRIC_NAMES)
    broken = _drive(route, controller=FlippedTorque(STIFF), name="broken")
    png = plot_paths({**out.results, "broken": broken}, route, tmp_path / "plots" / "paths.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert model_key("models/kia/lstm5-huber.pt") == "lstm5.huber"
    with pytest.raises(ValueError, match="train_routes"):
        run_all(route, pairs=("mpc_pid",))


def test_route_from_truth_needs_a_multiple_of_the_step(route):
    import polars as pl

    truth = pl.DataFrame({c: np.zeros(10) for c in ("x_m", "y_m", "yaw_rad", "speed_mps")}
                         | {"t_s": np.arange(10) * 0.01})
    with pytest.raises(ValueError, match="multiple"):
        route_from_truth(truth, dt_s=0.015)


@pytest.mark.skipif(not (KIA_TEST / "meta.yaml").exists(), reason="no simulated kia test drive")
def test_reference_route_rebuilds_the_road_of_the_test_drive():
    import polars as pl

    r = reference_route(KIA_TEST, ROOT / "dbc/kia_soul_ev")
    truth = pl.read_parquet(KIA_TEST / "truth.parquet")
    assert r.road is not None and len(r.t_s) == truth.height // 2
    lane = human_result(r).lane_offset_m
    assert np.allclose(lane, truth["lateral_error_m"].to_numpy()[::2], atol=1e-9)
    assert r.length_m == pytest.approx(float(truth["s_m"][-1] - truth["s_m"][0]), rel=1e-3)


@pytest.mark.skipif(not (ROOT / "models/kia/lstm5-huber.pt").exists(), reason="no trained kia model")
def test_nn_pair_runs_and_is_deterministic(route):
    import torch

    torch.set_num_threads(1)
    ctrl = NNPedals(ROOT / "models/kia/lstm5-huber.pt")
    a = _drive(route, controller=ctrl, max_time_s=3.0)
    b = _drive(route, controller=ctrl, max_time_s=3.0)  # reset() between runs: same outputs
    assert len(a.t_s) == 150 and np.array_equal(a.throttle, b.throttle) and np.array_equal(a.x_m, b.x_m)
    assert ((a.throttle >= 0) & (a.throttle <= 1) & (a.brake >= 0) & (a.brake <= 1)).all()


# ------------------------------------------------------------------ time-indexed reference, tuned PIDs

KIA_TRAIN = ROOT / "data/sim/kia/train_02"


def test_virtual_leader_waits_as_long_as_the_human():
    from pipeline.control.reference import VirtualLeader

    # the human drives 10 m at 1 m/s, stands 5 s, then drives on at 2 m/s
    t = np.arange(0.0, 25.0, 0.02)
    v = np.where(t < 10.0, 1.0, np.where(t < 15.0, 0.0, 2.0))
    s = np.r_[0.0, np.cumsum(v[1:] * 0.02)]
    lead = VirtualLeader(t, s, v, k_gap_per_s=0.5, dv_max_mps=2.0)
    c = lead.command(5.0, s_car_m=float(np.interp(5.0, t, s)), speed_mps=1.0)
    assert c.v_cmd_mps == pytest.approx(1.0) and not c.hold  # on the leader: its speed
    assert lead.command(5.0, 0.0, 0.0).v_cmd_mps == pytest.approx(3.0)  # 5 m behind: + clipped 2 m/s
    for tt in (10.5, 12.0, 14.9):  # standing behind the standing leader: hold, command 0
        c = lead.command(tt, 9.8, 0.0)
        assert c.hold and c.v_cmd_mps == 0.0
    c = lead.command(15.5, 10.0, 0.0)  # the human moved off: release
    assert not c.hold and c.v_cmd_mps > 1.0
    assert not lead.command(12.0, 5.0, 0.0).hold  # 5 m short of the stop: close the gap first


def _truth_stops(truth, v_stop=0.05, min_s=3.0):
    """(start, end) times of the human's standstills longer than min_s, from the truth table."""
    t, v = truth["t_s"].to_numpy(), truth["speed_mps"].to_numpy()
    stopped = np.r_[False, v < v_stop, False]
    edges = np.flatnonzero(np.diff(stopped.astype(int)))
    out = [(t[a] - t[0], t[min(b, len(t) - 1)] - t[0]) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    return [(a, b) for a, b in out if b - a > min_s]


@pytest.mark.skipif(not (KIA_TEST / "meta.yaml").exists(), reason="no simulated kia test drive")
def test_time_indexed_reference_waits_at_the_stops_and_finishes_like_the_human():
    import polars as pl

    r = reference_route(KIA_TEST, ROOT / "dbc/kia_soul_ev")
    truth = pl.read_parquet(KIA_TEST / "truth.parquet")
    res = _drive(r, "pp")
    assert res.completed
    stops = _truth_stops(truth)
    assert stops, "the test drive has no stop"
    for a, b in stops:
        if b >= float(truth["t_s"][-1] - truth["t_s"][0]) - 0.1:
            continue  # the final standstill: the run has completed by then
        inside = (res.t_s > a + 2.0) & (res.t_s < b - 0.5)
        assert np.all(res.speed_mps[inside] < 0.2), "the car must wait while the human stands"
        assert np.all(res.brake[inside] > 0.0)  # held with the brake, not by luck
        after = (res.t_s > b + 3.0) & (res.t_s < b + 6.0)
        assert after.any() and np.all(res.speed_mps[after] > 0.5), "and move off after the human's wait"
    s_truth = truth["s_m"].to_numpy() - float(truth["s_m"][0])
    t_truth = truth["t_s"].to_numpy() - float(truth["t_s"][0])
    t_human = t_truth[np.flatnonzero(s_truth >= s_truth[-1] - 5.0)[0]]  # the human at the same margin
    assert res.duration_s == pytest.approx(t_human, rel=0.15)


@pytest.mark.skipif(not (KIA_TRAIN / "meta.yaml").exists(), reason="no simulated kia training drive")
@pytest.mark.parametrize("tracker", ["pp", "mpc"])
def test_gains_tuned_in_closed_loop_drive_a_training_route(tracker):
    """Tuned (small budget) on train_02's route, the PID pair completes it inside the lane: checked
    against the road geometry rebuilt from meta.yaml (Road.project), not the loop's own metrics."""
    from pipeline.evaluate.closed_loop import drive_closed_loop, pid_pedals
    from pipeline.evaluate.closed_loop_tune import tune_closed_loop

    r = reference_route(KIA_TRAIN, ROOT / "dbc/kia_soul_ev")
    tuned = tune_closed_loop([r], tracker=tracker, tracker_params=DEFAULT_TRACKER_PARAMS[tracker],
                             drive=drive_closed_loop, seed=0, budget=3)
    assert tuned.n_evaluated == 3 and tuned.cost < 1000.0
    assert tuned.gains["lateral"].kp > 0.05  # the open-loop NNLS fit finds ~0 here (issue 22)
    trk = make_tracker(tracker, r.geometry, tuned.tracker_params)  # pure pursuit's look-ahead is tuned too
    res = drive_closed_loop(r, tracker=trk, controller=pid_pedals(r, tuned))
    assert res.completed
    proj = r.road.project(res.x_m, res.y_m)
    offset = np.abs(proj["lateral_error_m"])
    assert offset.max() < 0.5
    # distance driven along the road: from the start to within 5 m + tolerance of the human's end
    s_road = np.asarray(proj["s_m"])
    s_end = float(r.road.project(r.x_m[-1:], r.y_m[-1:])["s_m"][0])
    assert s_road[-1] > s_end - 6.5
    # never both pedals (the PID splits one signed command)
    assert not np.any((res.throttle > 0.01) & (res.brake > 0.01))


def test_both_pedals_share_and_comma_cost_by_hand():
    from pipeline.evaluate.closed_loop_metrics import both_pedals_share, comma_costs

    assert both_pedals_share([0.2, 0.2, 0.0, 0.005], [0.1, 0.0, 0.3, 0.5]) == pytest.approx(0.25)
    # a steady circle at 10 m/s, kappa 0.01: target = actual = 1 m/s^2, no jerk
    n = 100
    assert comma_costs(np.full(n, 10.0), np.full(n, 1.0), np.full(n, 0.01), 0.02) == pytest.approx((0, 0, 0))
    # 0.5 m/s^2 short of the target everywhere: 100 x 0.25 = 25, comma = 50 x 25
    lat, jerk, total = comma_costs(np.full(n, 10.0), np.full(n, 0.5), np.full(n, 0.01), 0.02)
    assert (lat, jerk, total) == pytest.approx((25.0, 0.0, 1250.0))


def test_n2c_pid_pedals_add_feedback_and_never_press_both(monkeypatch):
    import pipeline.control.n2c_controller as n2c
    from pipeline.control.pedals import N2CPIDPedals

    monkeypatch.setattr(n2c, "N2CController", _StubN2C)
    ctrl = N2CPIDPedals(_StubN2C(), {"longitudinal": PIDGains(0.5), "lateral": PIDGains(1.0)})
    ctrl.reset()
    # the stub answers torque 0.1, throttle 0.2, brake 0.3: net signed pedal -0.1
    thr, brk, tq = ctrl.step(5.0, 0.2, 5.0, 0.0, 0.02)  # on speed, 0.2 rad of steering short
    assert (thr, brk) == (0.0, pytest.approx(0.1)) and tq == pytest.approx(0.1 + 0.2)
    thr, brk, _ = ctrl.step(6.0, 0.0, 5.0, 0.0, 0.02)  # 1 m/s slow: -0.1 + 0.5 -> throttle 0.4
    assert thr == pytest.approx(0.4) and brk == 0.0


def test_pedal_noise_follows_the_pedal_travel(route):
    noise = {"throttle": 0.02, "brake": 0.01, "torque": 0.0125}
    res = _drive(route, seed=1, noise_rms=noise)
    assert res.completed
    released = res.throttle == 0.0
    assert not np.any((res.throttle > 0.0) & (res.brake > 0.0))  # a released pedal gets no noise
    assert released.any() and (~released).any()


def test_torque_feedforward_is_the_simulated_columns_steady_state_balance():
    """The lateral feedforward (column_torque_feedforward) against the simulated column's own torque
    balance in a steady turn: with the wheel held at the angle (step_angle) until the chassis settles,
    driver torque tau balances aligning + centring torques through the assist: tau (1 + K_a) =
    trail F_yf / ratio + c theta."""
    from pipeline.control.pedals import column_torque_feedforward
    from pipeline.sim.vehicle import SimVehicle

    p = VehicleParams.from_dict(load_vehicle(ROOT / "dbc/kia_soul_ev").constants, ignore_unknown=True)
    ff = column_torque_feedforward(p, 8.0)
    for v0, theta in ((8.0, 0.6), (12.0, -0.3)):
        car = SimVehicle(p, speed_mps=v0, steering_wheel_angle_rad=theta)
        for _ in range(1500):  # 15 s: speed held by a stiff throttle loop, wheel held at theta
            car.step_angle(min(max(0.3 + 0.5 * (v0 - car.vx), 0.0), 1.0), 0.0, theta, 0.01)
        v = car.speed_mps  # steady (the throttle loop's offset does not matter: ff reads this speed)
        assert abs(v - v0) < 1.0 and abs(car.ax) < 0.05
        need = (p.trail_m * car.f_yf / p.steering_ratio + p.centring_stiffness_nmpr * theta) / (
            1.0 + car.assist_gain(car.vx))
        assert ff(v, theta) * 8.0 == pytest.approx(need, rel=0.05)
        assert np.sign(ff(v, theta)) == np.sign(theta)


def test_runs_and_tuning_in_parallel_equal_the_serial_ones(route):
    """Forked workers change when runs are driven, never their metrics: run_all and the gain search with
    2 workers give exactly the serial results (each run is a pure function of its pair and seed)."""
    from pipeline.evaluate.closed_loop_tune import tune_closed_loop, tune_closed_loop_many

    kw = {"gains": {"pp": STIFF, "mpc": STIFF}, "pairs": ("pp_pid", "mpc_pid"), "max_time_s": 30.0,
          "noise_seeds": (1, 2), "noise_rms": {"throttle": 0.01, "brake": 0.01, "torque": 0.01}}
    serial = run_all(route, workers=1, **kw)
    parallel = run_all(route, workers=2, **kw)
    assert list(parallel.metrics) == list(serial.metrics)  # the same runs, recorded in the same order
    assert parallel.metrics == serial.metrics
    m = serial.metrics
    assert m["pid.noise1.pp_pid.cross_track_rms_m"] != m["pid.pp_pid.cross_track_rms_m"]  # seeds matter
    both = tune_closed_loop_many([route], trackers={t: DEFAULT_TRACKER_PARAMS[t] for t in ("pp", "mpc")},
                                 drive=drive_closed_loop, seed=0, budget=3, workers=2)
    for trk in ("pp", "mpc"):
        alone = tune_closed_loop([route], tracker=trk, tracker_params=DEFAULT_TRACKER_PARAMS[trk],
                                 drive=drive_closed_loop, seed=0, budget=3)
        assert both[trk].history == alone.history and both[trk].cost == alone.cost
        assert both[trk].gains == alone.gains and both[trk].tracker_params == alone.tracker_params


def test_the_gains_file_round_trips_exactly_and_drives_the_same(route):
    """closed_loop_gains@'s file (gains_to_json) read back gives the same gains, search record and tracker
    parameters to the last bit, so closed_loop@ driving with the file equals driving with the search."""
    from pipeline.evaluate.closed_loop_tune import gains_from_json, gains_to_json, tune_closed_loop_many

    tuned = tune_closed_loop_many([route], trackers={"pp": DEFAULT_TRACKER_PARAMS["pp"]},
                                  drive=drive_closed_loop, seed=1, budget=2)
    text = gains_to_json(tuned)
    back = gains_from_json(text)
    assert gains_to_json(back) == text and '"wall_s"' not in text  # same search, same bytes
    g, h = tuned["pp"], back["pp"]
    assert (h.gains, h.tracker_params, h.cost, h.history) == (g.gains, g.tracker_params, g.cost, g.history)
    kw = {"pairs": ("pp_pid",), "max_time_s": 20.0}
    assert run_all(route, gains=back, **kw).metrics == run_all(route, gains=tuned, **kw).metrics
    with pytest.raises(ValueError, match="gains.json: not a PID gains file"):
        gains_from_json('{"pp": {"gains": 1}}', "data/pid_gains/gains.json")
