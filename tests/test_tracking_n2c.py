"""The tracking N2C (issue 22, 4c): hindsight samples put the measured history, the recorded future and the
targets at the right rows (analytic signals, a gap, a null), the controller feeds the net the car's own
past causally, the leader's preview is its future speed, and a net trained briefly on one simulated drive
drives that (training) route in closed loop with no PID, checked against the simulator's truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch

from pipeline.control.pairs import make_tracker
from pipeline.control.reference import VirtualLeader
from pipeline.control.tracking_pedals import TrackingPedals
from pipeline.dataset.tracking import future_offsets, hindsight_samples, history_offsets, sample_rows
from pipeline.evaluate.closed_loop import (
    DEFAULT_TRACKER_PARAMS,
    ActuatorScale,
    drive_closed_loop,
    leader_preview,
    route_from_truth,
)
from pipeline.learn.tracking import train_tracking
from pipeline.models import build, load, save
from pipeline.sim.road import generate_road
from pipeline.sim.simulate import simulate_drive
from pipeline.sim.vehicle import VehicleParams
from pipeline.vehicle.signal_map import load_vehicle

ROOT = Path(__file__).resolve().parents[1]
HIST, SPEED, STEER = [-4, -2, 0], [2, 5], [3]
STEP_NS = 20_000_000


def _timeline(n: int = 40) -> pl.DataFrame:
    """Analytic channels of the row number k: speed 0.5 k, steering 0.01 k^2, throttle k / 1000, brake
    k / 2000, torque -k / 1000; a missing grid step after row 19 and a null steering angle at row 30."""
    k = np.arange(n, dtype=np.int64)
    t_ns = 1_000_000_000 + k * STEP_NS + np.where(k >= 20, STEP_NS, 0)  # row 20 is one grid step late
    steer = (0.01 * k ** 2).astype(float).tolist()
    steer[30] = None
    return pl.DataFrame({"t_ns": t_ns, "segment": np.zeros(n, np.int32), "speed_mps": 0.5 * k,
                         "steer_rad": steer, "throttle": k / 1000, "brake": k / 2000, "torque": -k / 1000})


def test_offsets_end_at_now_and_at_the_horizon():
    assert history_offsets(25, 5) == [-20, -15, -10, -5, 0]
    assert future_offsets(50, 10) == [10, 20, 30, 40, 50]
    assert future_offsets(4, 4) == [4]
    with pytest.raises(ValueError):
        history_offsets(0, 1)


def test_hindsight_samples_are_aligned_causal_and_never_cross_a_gap():
    s = hindsight_samples(_timeline(), history_offsets=HIST, speed_offsets=SPEED, steer_offsets=STEER)
    rows = s["row"]
    # runs: rows 0-19 (a missing step follows), 20-29 (row 30 has no steering), 31-39; a sample needs 4
    # rows before it and 5 after it inside its run
    assert rows.tolist() == [*range(4, 15), *range(24, 25), *range(35, 35)]
    k = rows[:, None].astype(float)
    X = s["X"].astype(np.float64)
    np.testing.assert_allclose(X[:, 0:3], 0.5 * (k + HIST), atol=1e-6)  # measured speed, oldest first
    np.testing.assert_allclose(X[:, 3:6], 0.01 * (k + HIST) ** 2, atol=1e-5)  # measured steering
    np.testing.assert_allclose(X[:, 6:8], 0.5 * (k + SPEED), atol=1e-6)  # desired: the recorded future
    np.testing.assert_allclose(X[:, 8:9], 0.01 * (k + STEER) ** 2, atol=1e-5)
    np.testing.assert_allclose(s["Y"], np.c_[k / 1000, k / 2000, -k / 1000], atol=1e-7)  # targets AT t
    t0 = 1_000_000_000
    assert s["t_ns"].tolist() == [t0 + r * STEP_NS + (STEP_NS if r >= 20 else 0) for r in rows.tolist()]


def test_sample_rows_of_a_run_too_short():
    assert sample_rows(np.array([0, 10]), np.array([9, 10]), 4, 5).tolist() == [14]


def _tracking_module(seed: int = 0):
    torch.manual_seed(seed)
    config = {"history_offsets": HIST, "speed_offsets": SPEED, "steer_offsets": STEER, "hidden": [8, 8]}
    net = build("tracking", **config)
    rng = np.random.default_rng(seed)
    X = rng.normal(5.0, 2.0, (200, net.n_in)).astype(np.float32)
    net.set_scaling(X, rng.uniform(0, 1, (200, 3)))
    return net, config, X


def test_numpy_step_equals_the_module_and_survives_the_model_file(tmp_path):
    net, config, X = _tracking_module()
    with torch.no_grad():
        want = net(torch.from_numpy(X)).double().numpy()
    f = load(save(tmp_path / "tracking.pt", net, name="tracking", config=config, meta={"rate_hz": 50.0})) \
        .module.numpy_forward()
    got = np.stack([f(x.astype(np.float64)) for x in X])
    np.testing.assert_allclose(got, want, atol=1e-5)
    # the encoding is relative to now: the same shape of history and future at another speed level
    # differs only through v_0 (its own feature), not through the differences
    z = net.encode(torch.from_numpy(X[:1] + np.r_[np.full(3, 1.0), np.zeros(3), np.full(2, 1.0), 0.0]
                                    .astype(np.float32)))
    z0 = net.encode(torch.from_numpy(X[:1]))
    np.testing.assert_allclose((z - z0).numpy()[0], np.r_[1.0, np.zeros(net.n_features - 1)], atol=1e-5)


def test_the_controller_feeds_the_cars_own_past_and_the_given_future(tmp_path):
    net, config, _ = _tracking_module()
    model = load(save(tmp_path / "tracking.pt", net, name="tracking", config=config, meta={"rate_hz": 50.0}))
    ctrl = TrackingPedals(model)
    seen = []
    ctrl._f = lambda x: (seen.append(x.copy()), np.array([2.0, -1.0, 0.3]))[1]
    for k in range(6):
        ctrl.preview([100.0 + k, 200.0 + k])
        out = ctrl.step(v_cmd_mps=-1.0, steer_cmd_rad=0.7, speed_mps=10.0 + k, steer_rad=0.1 * k, dt_s=0.02)
    assert out == (1.0, 0.0, 0.3)  # clipped to the target ranges
    for k, x in enumerate(seen):  # history offsets -4, -2, 0 of step k; before the run: its first sample
        past = [max(k + o, 0) for o in HIST]
        np.testing.assert_allclose(x, [*(10.0 + j for j in past), *(0.1 * j for j in past),
                                       100.0 + k, 200.0 + k, 0.7])
    ctrl.reset()
    ctrl.step(v_cmd_mps=3.0, steer_cmd_rad=0.2, speed_mps=1.0, steer_rad=0.0, dt_s=0.02)  # no preview:
    np.testing.assert_allclose(seen[-1][6:], [3.0, 3.0, 0.2])  # the tracker's speed command, held
    with pytest.raises(ValueError, match="50.0 Hz"):
        ctrl.step(3.0, 0.2, 1.0, 0.0, dt_s=0.01)


def test_leader_preview_is_the_leaders_future_speed_plus_todays_gap_term():
    t = np.arange(0.0, 20.0, 0.01)
    leader = VirtualLeader(t, 0.5 * 0.2 * t ** 2, 0.2 * t, k_gap_per_s=0.5, dv_max_mps=2.0)
    got = leader_preview(leader, 5.0, s_leader_m=2.5, s_car_m=1.5, steps=[10, 50], dt_s=0.02)
    np.testing.assert_allclose(got, [0.2 * 5.2 + 0.5, 0.2 * 6.0 + 0.5])
    far = leader_preview(leader, 5.0, s_leader_m=2.5, s_car_m=-20.0, steps=[10], dt_s=0.02)
    np.testing.assert_allclose(far, [0.2 * 5.2 + 2.0])  # the gap term is clipped to dv_max


@pytest.fixture(scope="module")
def drive():
    """A 60 s simulated human drive (straights and a bend of a campus road) and its route."""
    road = generate_road("train", length_m=800.0)
    params = VehicleParams.from_dict(load_vehicle(ROOT / "dbc/kia_soul_ev").constants, ignore_unknown=True)
    sim = simulate_drive(road, params, "normal", duration_s=60.0, seed=3)
    scale = ActuatorScale.from_vehicle_map(ROOT / "dbc/kia_soul_ev")
    return sim.truth, route_from_truth(sim.truth, name="train_x", road=road, vehicle=params, scale=scale)


def _write_timeline(truth: pl.DataFrame, scale: ActuatorScale, path: Path) -> None:
    """The truth at 50 Hz in the timeline's columns (normalised pedals and torque), as one drive."""
    t = truth[::2]
    thr, brk, tq = scale.to_normalised(t["throttle"].to_numpy(), t["brake_pressure_pa"].to_numpy(),
                                       t["steering_torque_nm"].to_numpy())
    path.mkdir(parents=True)
    pl.DataFrame({"t_ns": t["t_ns"], "segment": np.zeros(t.height, np.int32), "speed_mps": t["speed_mps"],
                  "steer_rad": t["steering_wheel_angle_rad"], "throttle": thr, "brake": brk, "torque": tq}
                 ).write_parquet(path / "part.parquet")


PARAMS = {"threads": 1, "history_steps": 25, "history_stride": 5, "speed_horizon_steps": 50,
          "speed_stride": 10, "steer_horizon_steps": 4, "steer_stride": 4, "hidden": [64, 64],
          "activation": "relu", "epochs": 40, "patience": 10, "batch_size": 128, "lr": 0.003, "decay": 1e-4,
          "adam_eps": 1e-7, "validation": {"block_s": 20.0, "val_every": 5},
          "augment": {"history_noise_mps": 0.0, "history_noise_rad": 0.0, "hold_steer": 0.0}}


@pytest.fixture(scope="module")
def trained(drive, tmp_path_factory):
    """The tracking N2C trained briefly on that drive's timeline (its only, training, drive)."""
    truth, route = drive
    tmp = tmp_path_factory.mktemp("tracking")
    _write_timeline(truth, route.scale, tmp / "timeline" / "drive=train_x")
    threads = torch.get_num_threads()
    train_tracking(tmp / "timeline", tmp / "tracking.pt", dataset="sim", train_drives=["train_x"],
                   params={"seed": 0, "device": "cpu", "tracking": PARAMS}, rate_hz=50.0,
                   checkpoint=tmp / "tracking.ckpt")
    torch.set_num_threads(threads)
    return load(tmp / "tracking.pt")


@pytest.mark.usefixtures("one_torch_thread")
@pytest.mark.parametrize("tracker", ["pp", "mpc"])
def test_a_briefly_trained_tracking_n2c_drives_its_training_route(drive, trained, tracker):
    truth, route = drive
    assert trained.meta["train_drives"] == ["train_x"] and trained.meta["steer_offsets"] == [4]
    trk = make_tracker(tracker, route.geometry, DEFAULT_TRACKER_PARAMS[tracker])
    res = drive_closed_loop(route, tracker=trk, controller=TrackingPedals(trained))
    assert res.completed, (res.fail_reason, res.fail_s_m)
    # against the simulator's truth: the human's path and speed at the car's nearest point of it
    hx, hy, hv = (truth[c].to_numpy() for c in ("x_m", "y_m", "speed_mps"))
    d2 = (res.x_m[:, None] - hx[None, :]) ** 2 + (res.y_m[:, None] - hy[None, :]) ** 2
    near = d2.argmin(axis=1)
    assert np.sqrt(d2.min(axis=1)).max() < 1.0  # never more than 1 m off the human's path
    assert np.hypot(res.x_m[-1] - hx[-1], res.y_m[-1] - hy[-1]) < 10.0  # ended near the human's end
    assert np.sqrt(np.mean((res.speed_mps - hv[near]) ** 2)) < 1.0  # speed error RMS
    assert res.throttle.max() > 0.05 and res.brake.max() > 0.01  # the net drove the car: no PID here
