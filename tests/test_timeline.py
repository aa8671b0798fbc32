"""Timeline resampling, segmentation and frame join against analytic signals and brute-force truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.timeline import resample as T
from pipeline.vehicle.signal_map import Channel, Vehicle, load_vehicle

T0 = 1_700_000_000_000_000_000  # an epoch in ns: float64 cannot hold these exactly (256 ns resolution)
MS = 1_000_000


# ------------------------------------------------------------------------------- a small vehicle map


def channel(name, si_unit, scale, rng_, resample="linear", stale_s=0.1, required=True, normalise="none",
            unit=""):
    return Channel(name=name, message="MSG", signal=name.upper(), bus="can0", unit=unit, si_unit=si_unit,
                   scale=scale, offset=0.0, range=rng_, resample=resample, stale_s=stale_s, required=required,
                   normalisation=normalise)


def make_vehicle(stale_s: float = 0.1) -> Vehicle:
    """KIA-like map: wheel speeds km/h, angle deg, throttle 0..254 counts, brake bar, torque N.m."""
    ch = {w: channel(w, "m/s", 1 / 3.6, (0.0, 45.0), stale_s=stale_s, unit="km/h")
          for w in ("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")}
    ch["steering_wheel_angle"] = channel("steering_wheel_angle", "rad", np.pi / 180, (-8.3776, 8.3776),
                                         stale_s=stale_s, normalise="symmetric", unit="deg")
    ch["throttle"] = channel("throttle", "1", 1 / 254, (0.0, 1.0), stale_s=stale_s, normalise="unit")
    ch["brake"] = channel("brake", "Pa", 1e5, (0.0, 1.5e7), stale_s=stale_s, normalise="unit", unit="bar")
    ch["steering_torque"] = channel("steering_torque", "N.m", 1.0, (-8.0, 8.0), stale_s=stale_s,
                                    normalise="symmetric", unit="N.m")
    ch["yaw_rate"] = channel("yaw_rate", "rad/s", 1.0, (-0.7, 0.7), "hold", 0.25, False, "symmetric")
    ch["accel_lon"] = channel("accel_lon", "m/s^2", 1.0, (-10.0, 10.0), required=False)
    return Vehicle(name="test_car", description="", path=Path("test_car.yaml"), bus_dbcs={}, constants={},
                   channels=ch)


def jittered_times(rng, hz: float, duration_s: float, jitter: float = 0.2, t0: int = T0) -> np.ndarray:
    """Sorted, unique sample times around a nominal rate with +-jitter*period uniform jitter."""
    period = 1e9 / hz
    n = int(duration_s * hz)
    t = t0 + np.round(np.arange(n) * period + rng.uniform(-jitter, jitter, n) * period).astype(np.int64)
    return np.unique(t)


def secs(t_ns: np.ndarray, t0: int = T0) -> np.ndarray:
    return (np.asarray(t_ns, dtype=np.int64) - t0).astype(np.float64) / 1e9


# -------------------------------------------------------------------------------------------- grid


def test_make_grid_whole_multiples_of_the_period_inside_the_span():
    start, end = T0 + 13 * MS + 7, T0 + 2_000 * MS - 1
    g = T.make_grid(start, end, 50)
    assert g.dtype == np.int64
    assert (g % (20 * MS) == 0).all() and (np.diff(g) == 20 * MS).all()
    assert g[0] >= start and g[0] - 20 * MS < start
    assert g[-1] <= end and g[-1] + 20 * MS > end
    assert T.period_ns(30) == 33_333_333
    assert T.make_grid(T0 + 1, T0 + 2, 50).size == 0
    with pytest.raises(ValueError):
        T.make_grid(0, 1, 0)


# -------------------------------------------------------------------------------------- resampling


def test_linear_interpolation_of_a_sine_within_the_analytic_bound():
    rng = np.random.default_rng(1)
    A, w = 2.0, 2 * np.pi * 1.5  # 1.5 Hz sine sampled at ~100 Hz with 20 % jitter
    t = jittered_times(rng, 100, 10)
    grid = T.make_grid(t[0], t[-1], 50)
    got = T.resample_channel(t, A * np.sin(w * secs(t)), grid, rule="linear", stale_ns=50 * MS)
    assert not np.isnan(got).any()
    err = np.abs(got - A * np.sin(w * secs(grid)))
    h = np.diff(t).max() / 1e9
    bound = h**2 / 8 * A * w**2  # |f - L| <= h^2/8 max|f''|
    assert err.max() <= bound
    assert err.max() > 0.05 * bound  # the check is not vacuous: real interpolation error is present
    # pointwise bound (g - t_l)(t_r - g)/2 max|f''| from the bracketing samples found by brute force
    left = np.array([t[t <= g].max() for g in grid])
    right = np.array([t[t >= g].min() for g in grid])
    local = (secs(grid) - secs(left)) * (secs(right) - secs(grid)) / 2 * A * w**2
    assert (err <= local + 1e-12).all()


def test_linear_is_exact_on_a_ramp_at_epoch_timestamps():
    rng = np.random.default_rng(2)
    t = jittered_times(rng, 100, 5)
    a, b = 3.25, -0.75
    grid = T.make_grid(t[0], t[-1], 50)
    got = T.resample_channel(t, a + b * secs(t), grid, rule="linear", stale_ns=50 * MS)
    np.testing.assert_allclose(got, a + b * secs(grid), rtol=0, atol=1e-12)
    # a grid point that coincides with a sample takes the sample value exactly
    exact = T.resample_channel(t, np.arange(t.size, dtype=float), t[5:8], rule="linear", stale_ns=MS)
    assert exact.tolist() == [5.0, 6.0, 7.0]


def _brute_hold(t, v, grid, stale):
    out = np.full(grid.size, np.nan)
    for k, g in enumerate(grid):
        before = np.flatnonzero(t <= g)
        if before.size and g - t[before[-1]] <= stale:
            out[k] = v[before[-1]]
    return out


def test_hold_returns_the_last_value_exactly_and_nulls_once_stale():
    rng = np.random.default_rng(3)
    t = np.sort(rng.choice(np.arange(0, 5_000) * MS, 300, replace=False)).astype(np.int64) + T0
    v = rng.integers(0, 7, t.size).astype(float) + rng.random(t.size)  # a step signal
    grid = T.make_grid(T0 - 100 * MS, T0 + 5_200 * MS, 100)
    stale = 30 * MS
    got = T.resample_channel(t, v, grid, rule="hold", stale_ns=stale)
    want = _brute_hold(t, v, grid, stale)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    assert (got[~np.isnan(got)] == want[~np.isnan(want)]).all()  # bit-exact
    assert np.isnan(got[grid < t[0]]).all()  # nothing before the first sample
    assert np.isnan(got[grid > t[-1] + stale]).all()


def _brute_linear_valid(t, grid, stale):
    ok = np.zeros(grid.size, dtype=bool)
    for k, g in enumerate(grid):
        if (t == g).any():
            ok[k] = True
        elif t[0] < g < t[-1]:
            ok[k] = t[t > g].min() - t[t < g].max() <= stale
    return ok


def test_linear_is_null_exactly_inside_gaps_longer_than_the_limit():
    t = T0 + np.arange(0, 3_000, 10, dtype=np.int64) * MS
    gap_long = (t > T0 + 500 * MS) & (t < T0 + 650 * MS)  # 150 ms interval > 100 ms limit
    gap_equal = (t > T0 + 1_000 * MS) & (t < T0 + 1_100 * MS)  # exactly 100 ms: still interpolated
    gap_tiny = (t > T0 + 2_000 * MS) & (t < T0 + 2_101 * MS)  # 110 ms
    t = t[~(gap_long | gap_equal | gap_tiny)]
    v = secs(t)
    grid = T.make_grid(T0 - 50 * MS, T0 + 3_100 * MS, 200)
    got = T.resample_channel(t, v, grid, rule="linear", stale_ns=100 * MS)
    want_ok = _brute_linear_valid(t, grid, 100 * MS)
    np.testing.assert_array_equal(~np.isnan(got), want_ok)
    inside_long = (grid > T0 + 500 * MS) & (grid < T0 + 650 * MS)
    assert np.isnan(got[inside_long]).all() and inside_long.sum() == 29
    assert not np.isnan(got[(grid >= T0 + 1_000 * MS) & (grid <= T0 + 1_100 * MS)]).any()
    np.testing.assert_allclose(got[want_ok], secs(grid[want_ok]), atol=1e-12)
    starts, ends = T.sample_gaps(t, 100 * MS)
    assert (starts - T0).tolist() == [500 * MS, 2_000 * MS]
    assert (ends - T0).tolist() == [650 * MS, 2_110 * MS]


def test_never_extrapolates_and_hold_lasts_the_staleness_limit_after_the_last_sample():
    t = T0 + np.array([100, 200, 300], dtype=np.int64) * MS
    v = np.array([1.0, 2.0, 3.0])
    grid = T0 + np.array([0, 99, 100, 150, 300, 301, 350, 351], dtype=np.int64) * MS
    lin = T.resample_channel(t, v, grid, rule="linear", stale_ns=100 * MS)
    np.testing.assert_array_equal(lin, [np.nan, np.nan, 1.0, 1.5, 3.0, np.nan, np.nan, np.nan])
    hold = T.resample_channel(t, v, grid, rule="hold", stale_ns=50 * MS)
    np.testing.assert_array_equal(hold, [np.nan, np.nan, 1.0, 1.0, 3.0, 3.0, 3.0, np.nan])
    edge = t[0] + np.array([-1, 0, 50 * MS, 50 * MS + 1])  # the limits are exact to the nanosecond
    hold = T.resample_channel(t, v, edge, rule="hold", stale_ns=50 * MS)
    np.testing.assert_array_equal(hold, [np.nan, 1.0, 1.0, np.nan])
    lin = T.resample_channel(t, v, edge, rule="linear", stale_ns=100 * MS - 1)
    assert np.isnan(lin[[0, 2, 3]]).all() and lin[1] == 1.0


def test_unsorted_input_and_duplicate_timestamps_are_resolved_deterministically():
    rng = np.random.default_rng(4)
    t = T0 + np.arange(200, dtype=np.int64) * 10 * MS
    v = rng.normal(size=t.size)
    dup_at = rng.choice(t.size, 15, replace=False)
    t_all = np.concatenate([t, t[dup_at]])
    v_all = np.concatenate([v, v[dup_at] + 100.0])  # the later arrival wins
    perm = rng.permutation(t_all.size)
    s = T.sort_samples(t_all[perm], v_all[perm])
    # truth: for each timestamp the value that arrived last
    want = {}
    for idx in perm:
        want[t_all[idx]] = v_all[idx]
    assert s.t_ns.tolist() == sorted(want)
    assert s.values.tolist() == [want[k] for k in sorted(want)]
    assert s.duplicates == 15
    arrivals = t_all[perm]
    brute_ooo = sum(1 for i in range(1, arrivals.size) if arrivals[i] < arrivals[:i].max())
    assert s.out_of_order == brute_ooo > 0
    grid = T.make_grid(t[0], t[-1], 50)
    a = T.resample_channel(t_all[perm], v_all[perm], grid, rule="linear", stale_ns=20 * MS)
    b = T.resample_channel(s.t_ns, s.values, grid, rule="linear", stale_ns=20 * MS)
    np.testing.assert_array_equal(a, b)


def test_non_finite_samples_are_missing_and_counted():
    t = T0 + np.arange(10, dtype=np.int64) * 10 * MS
    v = np.arange(10, dtype=float)
    v[[3, 4, 5]] = [np.nan, np.inf, np.nan]
    s = T.sort_samples(t, v)
    assert s.non_finite == 3 and s.t_ns.size == 7
    got = T.resample_channel(t, v, t, rule="linear", stale_ns=30 * MS)  # 20 -> 60 ms is 40 ms: a gap
    np.testing.assert_array_equal(np.isnan(got), np.isin(np.arange(10), [3, 4, 5]))
    got = T.resample_channel(t, v, t, rule="linear", stale_ns=40 * MS)
    np.testing.assert_allclose(got, np.arange(10))  # 20 -> 60 ms is a 40 ms interval: interpolated


def test_angle_resampling_unwraps_across_pi():
    t = T0 + np.arange(0, 2_000, 20, dtype=np.int64) * MS
    yaw_rate = 2.0  # rad/s: crosses +-pi several times
    yaw = T.wrap_angle(3.0 + yaw_rate * secs(t))
    grid = T.make_grid(t[0], t[-1], 100)
    got = T.resample_angle(t, yaw, grid, stale_ns=50 * MS)
    want = T.wrap_angle(3.0 + yaw_rate * secs(grid))
    d = np.abs(T.wrap_angle(got - want))
    assert d.max() < 1e-9 and got.min() >= -np.pi and got.max() < np.pi


# ------------------------------------------------------------------------------- segments and joins


def test_segment_ids_follow_runs_of_valid_rows():
    rng = np.random.default_rng(5)
    mask2d = rng.random((400, 3)) > 0.05
    seg = T.segment_ids(mask2d)
    valid = mask2d.all(axis=1)
    want, cur, prev = [], -1, False
    for ok in valid:
        if ok and not prev:
            cur += 1
        want.append(cur if ok else -1)
        prev = ok
    assert seg.dtype == np.int32 and seg.tolist() == want


def _brute_nearest(grid, ev, idx, tol):
    out = []
    for g in grid:
        d = np.abs(ev - g)
        best = d.min()
        if best > tol:
            out.append(-1)
            continue
        cands = np.flatnonzero(d == best)
        tmin = ev[cands].min()  # tie: earlier event; same time: first given
        out.append(int(idx[cands[ev[cands] == tmin][0]]))
    return out


def test_nearest_join_with_tolerance_ties_and_duplicates():
    rng = np.random.default_rng(6)
    ev = T0 + np.round(np.arange(300) * 33.333 * MS + rng.normal(0, 2 * MS, 300)).astype(np.int64)
    ev = np.delete(ev, np.arange(100, 130))  # dropped frames: a hole in the video
    ev = np.concatenate([ev, ev[:5]])  # repeated timestamps
    idx = np.arange(ev.size) + 1000
    perm = rng.permutation(ev.size)
    grid = T.make_grid(T0 - 100 * MS, ev.max() + 100 * MS, 50)
    grid = np.concatenate([grid, [ev[10] + 5 * MS]])
    ev_mid = np.array([T0, T0 + 10 * MS])
    for tol in (0, 10 * MS, 16 * MS):
        got = T.nearest_join(grid, ev[perm], idx[perm], tol)
        assert got.tolist() == _brute_nearest(grid, ev[perm], idx[perm], tol)
    # exact midpoint tie goes to the earlier event
    assert T.nearest_join(np.array([T0 + 5 * MS]), ev_mid, None, 5 * MS).tolist() == [0]
    assert T.nearest_join(np.array([T0 + 5 * MS]), ev_mid, None, 4 * MS).tolist() == [T.NO_MATCH]
    with pytest.raises(ValueError):
        T.nearest_join(grid, ev, -idx, 1)


# ---------------------------------------------------------------------------------- build_timeline


def drive_channels(rng, duration_s: float = 20.0, gap: tuple[int, int] | None = None):
    """Decoded (pre-SI) channels of an analytic drive; wheel speeds are ramps, so their mean is exact."""
    ch = {}
    for k, w in enumerate(("wheel_speed_fl", "wheel_speed_fr", "wheel_speed_rl", "wheel_speed_rr")):
        t = jittered_times(rng, 100, duration_s)
        ch[w] = (t, 36.0 + (2.0 + 0.5 * k) * secs(t))  # km/h
    t = jittered_times(rng, 100, duration_s)
    ch["steering_wheel_angle"] = (t, 90.0 - 9.0 * secs(t))  # deg, ramp
    t = jittered_times(rng, 50, duration_s)
    ch["throttle"] = (t, 12.7 * secs(t))  # counts: passes 254 (= 1.0) at 20 s
    t = jittered_times(rng, 50, duration_s)
    ch["brake"] = (t, 10.0 + 2.0 * secs(t))  # bar
    t = jittered_times(rng, 100, duration_s)
    ch["steering_torque"] = (t, -6.0 + 0.9 * secs(t))  # N.m: exceeds 8 after 15.6 s
    t = jittered_times(rng, 10, duration_s, jitter=0.05)
    ch["yaw_rate"] = (t, 0.01 * np.arange(t.size, dtype=float))
    if gap is not None:
        t, v = ch["wheel_speed_fl"]
        cut = (t > T0 + gap[0] * MS) & (t < T0 + gap[1] * MS)
        ch["wheel_speed_fl"] = (t[~cut], v[~cut])
    return ch


def test_build_timeline_contract_features_and_report():
    rng = np.random.default_rng(7)
    veh = make_vehicle()
    ch = drive_channels(rng)
    t, v = ch["steering_torque"]
    shuffle = rng.permutation(t.size)
    ch["steering_torque"] = (t[shuffle], v[shuffle])
    ch["not_in_map"] = (t, v)
    frames = T0 + np.arange(0, 20_000, 40, dtype=np.int64) * MS  # 25 fps camera
    pose_t = jittered_times(rng, 20, 20)
    pose = (pose_t, 5.0 * secs(pose_t), -1.0 * secs(pose_t), T.wrap_angle(0.5 * secs(pose_t) + 2.5))
    df, rep = T.build_timeline(ch, veh, rate_hz=50, frames_t_ns=frames, frame_tol_ns=20 * MS, pose=pose)

    assert list(df.columns)[:16] == list(T.TIMELINE_COLUMNS)
    assert list(df.columns)[16:] == ["yaw_rate_radps", "accel_lon_mps2"]
    for c, (dtype, _) in T.TIMELINE_COLUMNS.items():
        assert df.schema[c] == dtype, c
    g = df["t_ns"].to_numpy()
    s = secs(g)
    assert (g % (20 * MS) == 0).all() and (np.diff(g) == 20 * MS).all()
    assert rep.t0_ns % (20 * MS) == 0
    np.testing.assert_allclose(df["t_s"].to_numpy(), (g - rep.t0_ns) / 1e9)
    # speed = mean of the four wheel ramps, converted km/h -> m/s
    want_speed = np.mean([36.0 + (2.0 + 0.5 * k) * s for k in range(4)], axis=0) / 3.6
    np.testing.assert_allclose(df["speed_mps"].to_numpy(), want_speed, atol=1e-9)
    np.testing.assert_allclose(df["wheel_speed_rr_mps"].to_numpy(), (36.0 + 3.5 * s) / 3.6, atol=1e-9)
    np.testing.assert_allclose(df["steer_rad"].to_numpy(), np.deg2rad(90.0 - 9.0 * s), atol=1e-12)
    np.testing.assert_allclose(df["throttle"].to_numpy(), np.clip(12.7 * s / 254, 0, 1), atol=1e-12)
    np.testing.assert_allclose(df["brake"].to_numpy(), (10.0 + 2.0 * s) * 1e5 / 1.5e7, atol=1e-12)
    tq = np.clip(-6.0 + 0.9 * s, -8, 8)
    np.testing.assert_allclose(df["torque"].to_numpy(), tq / 8, atol=1e-12)
    assert rep.clipped["torque"] == int(np.count_nonzero(-6.0 + 0.9 * s > 8)) > 0
    assert rep.clipped["throttle"] == 0 and rep.clipped["brake"] == 0
    # frames: 25 fps, frame k at 40k ms; a row at 40k+20 ms is equidistant and takes the earlier frame
    want_frame = (g - T0) // MS // 40
    fr = df["frame"].to_numpy()
    assert (fr == want_frame).all() and rep.frame_rows_matched == df.height
    # pose: ramps are exact, yaw is unwrapped then wrapped
    in_pose = (g >= pose_t[0]) & (g <= pose_t[-1])
    np.testing.assert_array_equal(df["x_m"].is_not_null().to_numpy(), in_pose)  # not extrapolated
    np.testing.assert_allclose(df["x_m"].to_numpy()[in_pose], 5.0 * s[in_pose], atol=1e-9)
    np.testing.assert_allclose(df["y_m"].to_numpy()[in_pose], -s[in_pose], atol=1e-9)
    yaw_err = T.wrap_angle(df["yaw_rad"].to_numpy()[in_pose] - (0.5 * s[in_pose] + 2.5))
    assert np.abs(yaw_err).max() < 1e-9
    assert rep.pose_coverage == in_pose.mean()
    # hold channel, optional and absent channels
    assert rep.channels["yaw_rate"].rule == "hold"
    assert rep.missing_channels == ["accel_lon"] and df["accel_lon_mps2"].is_null().all()
    assert rep.ignored_channels == ["not_in_map"]
    assert rep.channels["steering_torque"].out_of_order > 0
    assert rep.segments == 1 and rep.segment_lengths == [df.height]
    assert df["segment"].unique().to_list() == [0]


def test_gap_on_a_required_channel_splits_segments_exactly_there():
    rng = np.random.default_rng(8)
    veh = make_vehicle()
    ch = drive_channels(rng, duration_s=12.0, gap=(4_000, 4_600))
    t_fl = ch["wheel_speed_fl"][0]
    before, after = t_fl[t_fl <= T0 + 4_000 * MS].max(), t_fl[t_fl >= T0 + 4_600 * MS].min()
    df, rep = T.build_timeline(ch, veh, rate_hz=50)
    g = df["t_ns"].to_numpy()
    seg = df["segment"].to_numpy()
    grid = T.make_grid(rep.t0_ns, g[-1], 50)
    # no timeline row strictly inside the gap; every row next to it is present
    assert not ((g > before) & (g < after)).any()
    assert g[g <= before].max() == grid[grid <= before].max()
    assert g[g >= after].min() == grid[grid >= after].min()
    assert rep.segments == 2 and set(seg[g < before]) == {0} and set(seg[g > after]) == {1}
    assert rep.segment_lengths == [int((g < before + 1).sum()), int((g > after - 1).sum())]
    cr = rep.channels["wheel_speed_fl"]
    assert cr.gaps == 1 and cr.gap_positions_ns == [[int(before), int(after)]]
    assert cr.longest_gap_s == (after - before) / 1e9
    assert rep.invalid_rows == rep.grid_rows - df.height
    # kept rows carry exact values right up to the gap: nothing bridged across it
    s = secs(g)
    np.testing.assert_allclose(df["wheel_speed_fl_mps"].to_numpy(), (36.0 + 2.0 * s) / 3.6, atol=1e-9)
    keep, rep2 = T.build_timeline(ch, veh, rate_hz=50, keep_invalid=True)
    assert keep.height == rep2.grid_rows
    gk = keep["t_ns"].to_numpy()
    inside = (gk > before) & (gk < after)
    assert keep["segment"].is_null().to_numpy()[inside].all()
    assert keep["wheel_speed_fl_mps"].is_null().to_numpy()[inside].all()


def test_build_timeline_errors_name_the_problem():
    veh = make_vehicle()
    ch = drive_channels(np.random.default_rng(9), duration_s=2.0)
    del ch["brake"]
    with pytest.raises(ValueError, match="brake"):
        T.build_timeline(ch, veh, rate_hz=50)


def test_units_travel_into_parquet_metadata(tmp_path):
    rng = np.random.default_rng(10)
    veh = make_vehicle()
    df, rep = T.build_timeline(drive_channels(rng, duration_s=2.0), veh, rate_hz=50)
    path = T.write_timeline(df, tmp_path / "drive=a" / "part.parquet", report=rep, vehicle=veh)
    units = T.read_units(path)
    assert (units["speed_mps"] == "m/s" and units["t_ns"].startswith("ns")
            and units["yaw_rate_radps"] == "rad/s")
    schema = pq.read_schema(path)
    assert schema.field("steer_rad").metadata[b"unit"].startswith(b"rad")
    assert not list(tmp_path.rglob("*.tmp"))
    again = T.write_timeline(df, tmp_path / "b.parquet", report=rep, vehicle=veh)
    assert again.read_bytes() == path.read_bytes()  # deterministic bytes
    with pytest.raises(ValueError, match="no unit"):
        T.with_units(df.with_columns(mystery=df["t_s"]), T.TIMELINE_UNITS)


def test_with_the_kia_soul_ev_map():
    yaml = Path(__file__).resolve().parents[1] / "dbc" / "kia_soul_ev" / "vehicle.yaml"
    veh = load_vehicle(yaml)
    ch = drive_channels(np.random.default_rng(11), duration_s=3.0)
    ch = {k: v for k, v in ch.items() if k in veh.channels}
    df, rep = T.build_timeline(ch, veh, rate_hz=50)
    assert df.height > 100 and rep.segments == 1
    assert df["throttle"].min() >= 0 and df["throttle"].max() <= 1
    assert df["torque"].min() >= -1 and df["torque"].max() <= 1
    assert rep.missing_channels == ["accel_lon", "accel_lat"]
