"""Path trackers (pure pursuit, MPC path follower) against analytic cases and a tiny kinematic-bicycle
rollout, the twist -> steering conversion's low-speed guard, and the four open-loop pairs on a drive."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipeline.control.mpc import MPCPathFollower
from pipeline.control.pairs import pair_predictions, tune_gains
from pipeline.control.path import ReferencePath, VehicleGeometry
from pipeline.control.pure_pursuit import PurePursuit, omega_to_steering_wheel, track_recorded

GEO = VehicleGeometry()  # the Kia's: L 2.57 m, ratio 13.7, lock 0.6115 rad, lag 0.1 s
DT = 0.02
KIA_TEST = Path(__file__).resolve().parents[1] / "data/timeline/kia/drive=test_01/part.parquet"


def _straight(n: int = 500, v: float = 5.0) -> ReferencePath:
    x = np.arange(n) * v * DT
    return ReferencePath.from_arrays(x, np.zeros(n), np.zeros(n), np.full(n, v))


def _circle(radius_m: float, v: float = 8.0, n: int = 3000, sign: float = 1.0):
    """Arrays of a drive round a circle (left turn for sign +1) starting at the origin heading +x."""
    th = np.arange(n) * v * DT / radius_m
    return (radius_m * np.sin(th), sign * radius_m * (1.0 - np.cos(th)), sign * th, np.full(n, v))


def _rollout(tracker, path: ReferencePath, y0_m: float, v: float, steps: int) -> np.ndarray:
    """Kinematic bicycle (rear axle, first-order steering lag) driven by the tracker -> lateral errors."""
    x, y, yaw, delta, errs, hint = 0.0, y0_m, 0.0, 0.0, [], 0
    a = 1.0 - math.exp(-DT / GEO.steering_delay_s)
    for _ in range(steps):
        cmd = tracker.step(path, x, y, yaw, v, delta * GEO.steering_ratio)
        target = omega_to_steering_wheel(cmd.v_cmd_mps, cmd.omega_cmd_radps, GEO.wheelbase_m, 1.0,
                                         GEO.max_road_wheel_angle_rad)
        delta += a * (target - delta)
        x, y = x + v * math.cos(yaw) * DT, y + v * math.sin(yaw) * DT
        yaw += v * math.tan(delta) / GEO.wheelbase_m * DT
        hint = path.nearest(x, y, hint)
        errs.append(path.frenet(hint, x, y, yaw)[1])
    return np.array(errs)


def test_reference_path_arc_length_curvature_and_search():
    path = ReferencePath.from_arrays(*_circle(25.0))
    assert path.s_m[-1] == pytest.approx(8.0 * DT * 2999, rel=1e-4)
    assert np.allclose(path.curvature_1pm, 1 / 25.0, rtol=1e-3)
    assert path.nearest(path.x_m[700] + 0.1, path.y_m[700], hint=650) == 700
    far = path.nearest(path.x_m[2500], path.y_m[2500], hint=0)  # out of the window: not found from 0
    assert far < 200
    la = path.lookahead_point(100, 5.0)
    assert la.s_m == pytest.approx(path.s_m[100] + 5.0)
    end = path.lookahead_point(len(path) - 1, 3.0)  # straight on beyond the end
    assert math.hypot(end.x_m - path.x_m[-1], end.y_m - path.y_m[-1]) == pytest.approx(3.0, rel=1e-6)
    still = ReferencePath.from_arrays([0.0, 0.03, -0.02, 0.01, 1.0], [0.0, 0.02, -0.01, 0.0, 0.0],
                                      np.zeros(5), [0.0, 0.0, 0.0, 0.0, 5.0])
    assert still.s_m[3] == 0.0  # standstill GNSS jitter adds no arc length


def test_pure_pursuit_straight_path_turns_towards_it():
    path, pp = _straight(), PurePursuit(GEO.wheelbase_m)
    assert pp.step(path, 1.0, 0.0, 0.0, 5.0).omega_cmd_radps == pytest.approx(0.0, abs=1e-12)
    pp.reset()
    assert pp.step(path, 1.0, 0.5, 0.0, 5.0).omega_cmd_radps < -0.1  # left of the path: turn right
    pp.reset()
    assert pp.step(path, 1.0, -0.5, 0.0, 5.0).omega_cmd_radps > 0.1


@pytest.mark.parametrize(("radius_m", "sign"), [(20.0, 1.0), (50.0, 1.0), (30.0, -1.0)])
def test_pure_pursuit_on_a_circle_commands_v_over_r(radius_m, sign):
    v = 8.0
    path, pp = ReferencePath.from_arrays(*_circle(radius_m, v, sign=sign)), PurePursuit(GEO.wheelbase_m)
    cmd = pp.step(path, path.x_m[500], path.y_m[500], path.yaw_rad[500], v)
    assert cmd.omega_cmd_radps == pytest.approx(sign * v / radius_m, rel=0.02)
    steer = omega_to_steering_wheel(cmd.v_cmd_mps, cmd.omega_cmd_radps, GEO.wheelbase_m, GEO.steering_ratio,
                                    GEO.max_road_wheel_angle_rad)
    assert steer == pytest.approx(sign * math.atan(GEO.wheelbase_m / radius_m) * GEO.steering_ratio, rel=0.02)


def test_low_speed_guard_and_lock():
    L, ratio, lock = GEO.wheelbase_m, GEO.steering_ratio, GEO.max_road_wheel_angle_rad
    assert omega_to_steering_wheel(0.0, 0.0, L, ratio, lock) == 0.0
    low = omega_to_steering_wheel(0.1, 0.01, L, ratio, lock)  # omega read at v_min = 0.5 m/s
    assert low == pytest.approx(math.atan(L * 0.01 / 0.5) * ratio)
    assert omega_to_steering_wheel(0.0, 5.0, L, ratio, lock) == pytest.approx(lock * ratio)  # clipped, finite
    out = omega_to_steering_wheel(np.array([10.0, 10.0]), np.array([1.0, -1.0]), L, ratio, lock)
    assert np.allclose(out, [math.atan(0.257) * ratio, -math.atan(0.257) * ratio])


def test_mpc_on_a_circle_converges_to_the_kinematic_angle():
    radius_m, v = 30.0, 8.0
    path, mpc = ReferencePath.from_arrays(*_circle(radius_m, v)), MPCPathFollower(GEO)
    errs = _rollout(mpc, path, 0.0, v, 500)
    cmd = mpc.step(path, path.x_m[600], path.y_m[600], path.yaw_rad[600], v,
                   math.atan(GEO.wheelbase_m / radius_m) * GEO.steering_ratio)
    delta = math.atan(GEO.wheelbase_m * cmd.omega_cmd_radps / cmd.v_cmd_mps)
    assert delta == pytest.approx(math.atan(GEO.wheelbase_m / radius_m), rel=0.02)
    assert np.abs(errs).max() < 0.05
    assert mpc.last_status == "solved" and mpc.n_failed == 0


@pytest.mark.parametrize("name", ["mpc", "pp"])
def test_trackers_reduce_a_lateral_offset(name):
    path = ReferencePath.from_arrays(*_circle(40.0, 8.0))
    tracker = MPCPathFollower(GEO) if name == "mpc" else PurePursuit(GEO.wheelbase_m)
    errs = _rollout(tracker, path, 1.0, 8.0, 500)  # 10 s from 1 m left of the path
    assert abs(errs[0]) > 0.9
    assert np.abs(errs[-50:]).max() < 0.1
    if name == "mpc":
        assert tracker.n_failed == 0 and tracker.n_solves == 500


def _circle_drive(radius_m: float = 30.0, v: float = 8.0, n: int = 1500) -> pl.DataFrame:
    x, y, yaw, speed = _circle(radius_m, v, n)
    steer = np.full(n, math.atan(GEO.wheelbase_m / radius_m) * GEO.steering_ratio)
    t_ns = 1_600_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 20_000_000
    return pl.DataFrame({"t_ns": t_ns, "t_s": np.arange(n) * DT, "segment": np.zeros(n, np.int32),
                         "speed_mps": speed, "steer_rad": steer, "throttle": np.full(n, 0.1),
                         "brake": np.zeros(n), "torque": np.full(n, 0.02), "x_m": x, "y_m": y,
                         "yaw_rad": yaw})


def test_track_recorded_on_a_circle_drive():
    drive = _circle_drive()
    pp = track_recorded(drive, PurePursuit(GEO.wheelbase_m), GEO)
    assert pp.columns[:3] == ["t_ns", "segment", "t_run_s"] and pp.height == drive.height
    steer = drive["steer_rad"].to_numpy()
    # PP tracks the human's steering (but for the last look-ahead, where the path runs out straight)
    assert np.allclose(pp["steer_cmd_rad"].to_numpy()[:-50], steer[:-50], rtol=0.02)
    path = ReferencePath.from_timeline(drive)
    loop = PurePursuit(GEO.wheelbase_m)  # the vectorised batch equals step() per row
    steps = [loop.step(path, *r)[1] for r in drive.select("x_m", "y_m", "yaw_rad", "speed_mps").rows()]
    assert np.allclose(pp["omega_cmd_radps"].to_numpy(), steps, atol=1e-9)
    mpc = track_recorded(drive, MPCPathFollower(GEO), GEO)
    assert np.allclose(mpc["steer_cmd_rad"].to_numpy()[50:-150], steer[50:-150], rtol=0.03)


def _small_model(tmp_path):
    torch = pytest.importorskip("torch")
    from pipeline.models import build, load, save

    torch.manual_seed(0)
    config = {"n_in": 2, "n_out": 3, "channels": [8] * 5}
    norm = {"inputs": {"speed_mps": {"mean": 5.0, "std": 5.0}, "steer_rad": {"mean": 0.0, "std": 0.3}},
            "targets": {t: {"mean": 0.0, "std": 1.0} for t in ("throttle", "brake", "torque")}}
    meta = {"norm": norm, "inputs": ["speed_mps", "steer_rad"], "targets": ["throttle", "brake", "torque"]}
    return load(save(tmp_path / "conv.pt", build("conv", **config), name="conv", config=config, meta=meta))


@pytest.mark.skipif(not KIA_TEST.is_file(), reason="kia test drive timeline not on disk")
@pytest.mark.usefixtures("one_torch_thread")
def test_four_pairs_on_the_kia_test_drive(tmp_path):
    from pipeline.evaluate.metrics import error_metrics
    from pipeline.timeline.runs import usable_runs

    drive = pl.read_parquet(KIA_TEST)
    _, lengths = usable_runs(drive, ["x_m", "y_m", "yaw_rad", "speed_mps", "steer_rad"])
    model = _small_model(tmp_path)
    gains = tune_gains([drive.slice(0, 1500)], tracker="pp", geometry=GEO)  # any gains do here
    for tracker in ("pp", "mpc"):
        for controller in ("nn", "pid"):
            df = pair_predictions(drive, tracker=tracker, controller=controller, model=model, gains=gains,
                                  geometry=GEO)
            assert df.height == int(lengths.sum()) > 5000
            pred = df.select("throttle_pred", "brake_pred", "torque_pred", "v_cmd_mps", "steer_cmd_rad")
            assert np.isfinite(pred.to_numpy()).all(), (tracker, controller)
            m = error_metrics(df, ["throttle", "brake", "torque"])
            assert all(m[t]["n"] == df.height for t in ("throttle", "brake", "torque"))
            if controller == "pid":
                out = df.select("throttle_pred", "brake_pred").to_numpy()
                assert (np.minimum(out[:, 0], out[:, 1]) == 0).all()
