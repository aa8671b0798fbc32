"""Feature derivation and normalisation statistics against values computed independently with numpy."""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pytest

from pipeline.dataset import norm as N
from pipeline.timeline import channels as F
from tests.test_timeline import channel


def test_speed_is_the_mean_of_the_wheels_and_propagates_missing():
    fl, fr, rl, rr = (np.array([1.0, 2.0, np.nan, 4.0]) * k for k in (1, 2, 3, 4))
    got = F.speed_from_wheels([fl, fr, rl, rr])
    np.testing.assert_array_equal(got, [2.5, 5.0, np.nan, 10.0])
    with pytest.raises(ValueError):
        F.speed_from_wheels([])


def test_channel_features_clip_normalise_and_count():
    chans = {
        "wheel_speed_fl": channel("wheel_speed_fl", "m/s", 1.0, (0.0, 45.0)),
        "wheel_speed_fr": channel("wheel_speed_fr", "m/s", 1.0, (0.0, 45.0)),
        "throttle": channel("throttle", "1", 1.0, (0.0, 1.0), normalise="unit"),
        "brake": channel("brake", "Pa", 1.0, (0.0, 1.0e7), normalise="unit"),
        "steering_torque": channel("steering_torque", "N.m", 1.0, (-5.0, 5.0), normalise="symmetric"),
        "x_custom": channel("x_custom", "V", 1.0, (0.0, 10.0), required=False),
        "accel_lat": channel("accel_lat", "m/s^2", 1.0, (-10.0, 10.0), required=False),
    }
    si = {
        "wheel_speed_fl": np.array([10.0, -0.5, 50.0, np.nan]),
        "wheel_speed_fr": np.array([12.0, 0.5, 40.0, 3.0]),
        "throttle": np.array([0.25, 1.5, -0.1, np.nan]),
        "brake": np.array([5e6, 2e7, 0.0, 1e6]),
        "steering_torque": np.array([2.5, -7.0, 0.0, -2.5]),
        "x_custom": np.array([1.0, 2.0, 3.0, 11.0]),
    }
    cols, clipped = F.channel_features(si, chans, 4)
    np.testing.assert_array_equal(cols["wheel_speed_fl_mps"], [10.0, 0.0, 45.0, np.nan])
    np.testing.assert_array_equal(cols["speed_mps"], [11.0, 0.25, 42.5, np.nan])
    np.testing.assert_array_equal(cols["throttle"], [0.25, 1.0, 0.0, np.nan])
    np.testing.assert_array_equal(cols["brake"], [0.5, 1.0, 0.0, 0.1])
    np.testing.assert_array_equal(cols["torque"], [0.5, -1.0, 0.0, -0.5])
    np.testing.assert_array_equal(cols["x_custom"], [1.0, 2.0, 3.0, 10.0])
    assert np.isnan(cols["accel_lat_mps2"]).all() and np.isnan(cols["steer_rad"]).all()
    assert clipped == {"wheel_speed_fl_mps": 2, "wheel_speed_fr_mps": 0, "throttle": 2, "brake": 1,
                       "torque": 1, "x_custom": 1}
    _, clipped_kept = F.channel_features(si, chans, 4, count_where=np.array([True, False, True, True]))
    assert clipped_kept["throttle"] == 1 and clipped_kept["wheel_speed_fl_mps"] == 1
    assert F.extra_column_units(chans) == {"x_custom": "V", "accel_lat_mps2": "m/s^2"}


def test_a_map_that_cannot_meet_the_target_contract_is_refused():
    bad = {"throttle": channel("throttle", "1", 1.0, (0.0, 100.0), normalise="none")}
    with pytest.raises(ValueError, match="throttle.*contract"):
        F.channel_features({"throttle": np.array([50.0])}, bad, 1)


def _windows(rng, n, length, drives=("a", "b")):
    X = rng.normal([10.0, 0.1], [3.0, 0.4], size=(n, length, 2)).astype(np.float32)
    Y = rng.random((n, length, 3)).astype(np.float32)
    return pl.DataFrame({
        "drive": [drives[i % len(drives)] for i in range(n)],
        "segment": pl.Series(np.zeros(n, np.int32)),
        "t0_ns": pl.Series(np.arange(n, dtype=np.int64)),
        "X": pl.Series(X, dtype=pl.Array(pl.Float32, (length, 2))),
        "Y": pl.Series(Y, dtype=pl.Array(pl.Float32, (length, 3))),
    }), X, Y


def test_fit_norm_equals_numpy_statistics_and_round_trips_json(tmp_path):
    rng = np.random.default_rng(20)
    train, X, Y = _windows(rng, 300, 25)
    norm = N.fit_norm(train)
    assert list(norm["inputs"]) == ["speed_mps", "steer_rad"]
    assert list(norm["targets"]) == ["throttle", "brake", "torque"]
    x64 = X.astype(np.float64).reshape(-1, 2)
    y64 = Y.astype(np.float64).reshape(-1, 3)
    for k, name in enumerate(norm["inputs"]):
        assert norm["inputs"][name]["mean"] == pytest.approx(x64[:, k].mean(), rel=1e-12)
        assert norm["inputs"][name]["std"] == pytest.approx(x64[:, k].std(), rel=1e-12)
    for k, name in enumerate(norm["targets"]):
        assert norm["targets"][name]["mean"] == pytest.approx(y64[:, k].mean(), rel=1e-12)
        assert norm["targets"][name]["std"] == pytest.approx(y64[:, k].std(), rel=1e-12)
    assert norm["fitted_on"] == {"split": "train", "drives": ["a", "b"], "windows": 300, "timesteps": 25}
    p1 = N.save_norm_json(norm, tmp_path / "norm.json")
    p2 = N.save_norm_json(json.loads(p1.read_text()), tmp_path / "again.json")
    assert p1.read_bytes() == p2.read_bytes()
    assert N.load_norm_json(p1) == norm


def test_apply_and_invert_norm():
    rng = np.random.default_rng(21)
    train, X, _ = _windows(rng, 50, 10)
    norm = N.fit_norm(train)
    Z = N.apply_norm(X, norm)
    assert Z.dtype == np.float32
    z64 = Z.astype(np.float64).reshape(-1, 2)
    np.testing.assert_allclose(z64.mean(axis=0), 0.0, atol=1e-5)
    np.testing.assert_allclose(z64.std(axis=0), 1.0, atol=1e-5)
    np.testing.assert_allclose(N.invert_norm(Z, norm, "inputs"), X, rtol=1e-5)
    inplace = X.copy()
    out = N.apply_norm(inplace, norm, inplace=True)
    assert out is inplace and np.array_equal(out, Z)
    const = dict(norm, inputs={"a": {"mean": 2.0, "std": 0.0}, "b": {"mean": 0.0, "std": 1.0}})
    np.testing.assert_array_equal(N.apply_norm(np.array([[3.0, 4.0]]), const), [[1.0, 4.0]])
    with pytest.raises(ValueError):
        N.apply_norm(np.zeros((2, 5)), norm)


def test_bad_statistics_are_rejected(tmp_path):
    p = tmp_path / "norm.json"
    p.write_text(json.dumps({"inputs": {"speed_mps": {"mean": 1.0}}, "targets": {}}))
    with pytest.raises(ValueError, match="norm.json"):
        N.load_norm_json(p)
    rng = np.random.default_rng(22)
    train, _, _ = _windows(rng, 3, 4)
    bad = train.with_columns(pl.Series("X", np.full((3, 4, 2), np.nan, np.float32),
                                       dtype=pl.Array(pl.Float32, (4, 2))))
    with pytest.raises(ValueError, match="NaN"):
        N.fit_norm(bad)


def test_vehicle_speed_gives_speed_mps_when_no_wheel_speed_is_mapped():
    chans = {"vehicle_speed": channel("vehicle_speed", "m/s", 1.0, (0.0, 60.0)),
             "steering_wheel_angle": channel("steering_wheel_angle", "rad", 1.0, (-8.0, 8.0))}
    si = {"vehicle_speed": np.array([10.0, -1.0, 70.0, np.nan])}
    assert F.speed_source(chans) == "vehicle_speed"
    cols, clipped = F.channel_features(si, chans, 4)
    np.testing.assert_array_equal(cols["speed_mps"], [10.0, 0.0, 60.0, np.nan])
    assert clipped == {"speed_mps": 2}
    assert "vehicle_speed_mps" not in cols
    assert all(np.isnan(cols[f"{w}_mps"]).all() for w in F.WHEEL_CHANNELS)
    assert F.column_for("vehicle_speed", chans) == "speed_mps" and F.extra_column_units(chans) == {}
    # not given in this drive: speed_mps is all-NaN, and still no extra column
    cols, _ = F.channel_features({}, chans, 3)
    assert np.isnan(cols["speed_mps"]).all() and "vehicle_speed_mps" not in cols


def test_wheel_speeds_win_over_vehicle_speed_which_becomes_an_extra_column():
    chans = {w: channel(w, "m/s", 1.0, (0.0, 45.0)) for w in ("wheel_speed_fl", "wheel_speed_fr")}
    chans["vehicle_speed"] = channel("vehicle_speed", "m/s", 1.0, (0.0, 60.0), required=False)
    si = {"wheel_speed_fl": np.array([10.0, 20.0]), "wheel_speed_fr": np.array([12.0, 22.0]),
          "vehicle_speed": np.array([11.5, 21.5])}
    assert F.speed_source(chans) == "wheels"
    cols, _ = F.channel_features(si, chans, 2)
    np.testing.assert_array_equal(cols["speed_mps"], [11.0, 21.0])
    np.testing.assert_array_equal(cols["vehicle_speed_mps"], [11.5, 21.5])
    assert F.extra_column_units(chans) == {"vehicle_speed_mps": "m/s"}
    assert F.speed_source({"throttle": None}) == "none"
