"""Udacity export folder -> canonical timeline: the real steering.csv fixture against independent numpy
interpolation, bad input (corrupt rows, missing files), geodesy against known points, and the round trip
simulator -> export -> import against the simulator truth within stated bounds; camera JPEGs -> frame
shards against cv2.imread of each file, with deleted / truncated JPEGs counted as dropped."""

from __future__ import annotations

import csv
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import polars as pl
import pytest

from pipeline.quality import video_quality
from pipeline.sim.camera import CameraParams
from pipeline.sim.road import generate_road
from pipeline.sim.simulate import simulate_drive
from pipeline.sim.udacity_export import (
    ANGLE_STEP_RAD,
    BRAKE_FULL_PEDAL_PA,
    BRAKE_PEDAL_RANGE,
    PEDAL_STEPS,
    SPEED_STEP_MPS,
    THROTTLE_PEDAL_RANGE,
    write_udacity_drive,
)
from pipeline.sim.vehicle import VehicleParams
from pipeline.timeline.resample import TIMELINE_COLUMNS
from pipeline.udacity.bagdump import read_udacity_drive, udacity_timeline
from pipeline.udacity.export import UdacityFormatError, read_udacity_csv, udacity_frames
from pipeline.udacity.geodesy import WGS84_A_M, WGS84_F, enu_to_geodetic, geodetic_to_ecef, geodetic_to_enu
from pipeline.vehicle.signal_map import load_vehicle
from pipeline.video.codec import open_frame_shards

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(__file__).resolve().parents[2] / "shared"
FIXTURE = SHARED / "fixtures" / "udacity" / "steering.csv"
RATE_HZ = 20.0
P_NS = 50_000_000


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(REPO / "dbc" / "lincoln_mkz" / "vehicle.yaml")


@pytest.fixture()
def real_drive(tmp_path):
    if not FIXTURE.is_file():
        pytest.skip(f"shared fixtures not available ({FIXTURE})")
    d = tmp_path / "real"
    d.mkdir()
    shutil.copy(FIXTURE, d / "steering.csv")
    return d


def fixture_columns(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with open(path, newline="") as fh:
        r = list(csv.reader(fh))[1:]
    return np.array([int(x[0]) for x in r], dtype=np.int64), np.array([[float(v) for v in x[1:]] for x in r])


# --------------------------------------------------------------------------------- the real fixture


def test_real_steering_csv_onto_the_timeline(real_drive, vehicle):
    t, v = fixture_columns(real_drive / "steering.csv")
    df, rep = udacity_timeline(real_drive, vehicle, rate_hz=RATE_HZ)
    assert list(df.columns) == list(TIMELINE_COLUMNS)
    g = df["t_ns"].to_numpy()
    assert (g % P_NS == 0).all() and (np.diff(g) == P_NS).all()
    assert 0 <= g[0] - t[0] < P_NS and 0 <= t[-1] - g[-1] < P_NS  # the whole span, no extrapolation
    rel = lambda x: (x - t[0]).astype(np.float64)  # noqa: E731
    np.testing.assert_allclose(df["steer_rad"].to_numpy(), np.interp(rel(g), rel(t), v[:, 0]),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(df["speed_mps"].to_numpy(), np.interp(rel(g), rel(t), v[:, 2]),
                               rtol=0, atol=1e-11)
    np.testing.assert_allclose(df["torque"].to_numpy(), np.interp(rel(g), rel(t), v[:, 1]) / 8.0, atol=1e-12)
    assert df["segment"].unique().to_list() == [0]
    for c in ("throttle", "brake", "wheel_speed_fl_mps", "wheel_speed_rr_mps", "frame", "x_m", "yaw_rad"):
        assert df[c].null_count() == df.height, c
    assert set(rep.missing_channels) == {"throttle", "brake"}
    assert rep.channels["vehicle_speed"].samples == 3000 and rep.channels["vehicle_speed"].gaps == 0
    assert any("throttle.csv" in n for n in rep.notes)  # optional files listed as not present


def test_corrupt_rows_are_skipped_with_their_line_numbers(real_drive, vehicle):
    f = real_drive / "steering.csv"
    lines = f.read_text().split("\n")
    lines[99] = "1479426203,abc,0.1,25.0"  # line 100: non-numeric angle
    lines[199] = lines[199].rsplit(",", 1)[0]  # line 200: a field missing
    lines[299] = lines[299].replace("1479", "14.79", 1)  # line 300: timestamp not an integer
    f.write_text("\n".join(lines))
    df, rep = udacity_timeline(real_drive, vehicle, rate_hz=RATE_HZ)
    assert rep.channels["steering_wheel_angle"].samples == 2997
    assert any("steering.csv: skipped 3 unparsable row(s) at line(s) [100, 200, 300]" in n for n in rep.notes)
    _, frep = read_udacity_csv(f, {"timestamp": "int", "angle": "float"})
    assert (frep.rows, frep.rows_used, frep.bad_lines) == (3000, 2997, [100, 200, 300])
    assert df.height > 0
    with pytest.raises(UdacityFormatError,
                       match=r"steering\.csv:100: cannot parse '1479426203,abc,0.1,25.0'"):
        udacity_timeline(real_drive, vehicle, rate_hz=RATE_HZ, bad_rows="error")


def test_missing_inputs_give_clear_errors(tmp_path, vehicle):
    with pytest.raises(UdacityFormatError, match="not a directory"):
        udacity_timeline(tmp_path / "nope", vehicle, rate_hz=RATE_HZ)
    (tmp_path / "throttle.csv").write_text("timestamp,throttle_input\n1,0.2\n")
    with pytest.raises(UdacityFormatError, match=r"missing steering\.csv, needed for required channel\(s\)"):
        udacity_timeline(tmp_path, vehicle, rate_hz=RATE_HZ)
    (tmp_path / "steering.csv").write_text("timestamp,angle,speed\n1,0.1,2.0\n")
    with pytest.raises(UdacityFormatError, match=r"steering\.csv: header .* lacks column\(s\) \['torque'\]"):
        udacity_timeline(tmp_path, vehicle, rate_hz=RATE_HZ)
    (tmp_path / "steering.csv").write_text("")
    with pytest.raises(UdacityFormatError, match="empty file"):
        udacity_timeline(tmp_path, vehicle, rate_hz=RATE_HZ)


def test_older_exports_with_seq_and_latitude_columns(tmp_path, vehicle):
    """Earlier bagdump versions: a leading seq column, gps.csv as seq,timestamp,latitude,longitude."""
    t0 = 1_479_426_201_000_000_000
    t = t0 + np.arange(200, dtype=np.int64) * 20_000_000
    with open(tmp_path / "steering.csv", "w") as fh:
        fh.write("seq,timestamp,angle,torque,speed\n")
        fh.writelines(f"{i},{ti},{0.01 * i},0.0,{10.0}\n" for i, ti in enumerate(t))
    tg = t0 + np.arange(4, dtype=np.int64) * 1_000_000_000
    lat = 37.4 + np.arange(4) * 1e-4  # due north, ~11.1 m per fix
    with open(tmp_path / "gps.csv", "w") as fh:
        fh.write("seq,timestamp,latitude,longitude\n")
        fh.writelines(f"{i},{ti},{float(la)!r},-122.1\n"
                      for i, (ti, la) in enumerate(zip(tg, lat, strict=True)))
    drive = read_udacity_drive(tmp_path, vehicle)
    assert drive.origin == (37.4, -122.1, 0.0)
    np.testing.assert_allclose(drive.pose[1], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.diff(drive.pose[2]), 11.1, atol=0.02)
    np.testing.assert_allclose(drive.pose[3], math.pi / 2, atol=1e-6)  # heading north
    df, rep = udacity_timeline(tmp_path, vehicle, rate_hz=RATE_HZ)
    np.testing.assert_allclose(df["steer_rad"].to_numpy()[:5], [0.0, 0.025, 0.05, 0.075, 0.1], atol=1e-12)
    assert df["y_m"].null_count() < df.height


# ----------------------------------------------------------------------------------------- geodesy


def test_geodesy_against_known_points_and_round_trip():
    b = WGS84_A_M * (1 - WGS84_F)
    np.testing.assert_allclose(geodetic_to_ecef(np.array([0.0, 90.0, 0.0]), np.array([0.0, 0.0, 90.0]),
                                                np.array([0.0, 0.0, 100.0])),
                               [[WGS84_A_M, 0, 0], [0, 0, b], [0, WGS84_A_M + 100.0, 0]], atol=1e-6)
    origin = (37.3995, -122.108, 12.0)
    rng = np.random.default_rng(0)
    e, n, u = rng.uniform(-5000, 5000, 50), rng.uniform(-5000, 5000, 50), rng.uniform(-20, 20, 50)
    lat, lon, alt = enu_to_geodetic(e, n, u, origin)
    back = geodetic_to_enu(lat, lon, alt, origin)
    np.testing.assert_allclose(back, np.stack([e, n, u], axis=1), atol=1e-6)
    # one degree of latitude at 37.4 N is 110.99 km of meridian arc; a point on the same parallel lies
    # x = N cos(lat) dlon east and, the parallel curving poleward in the tangent plane, x^2 tan(lat) / 2N
    # north
    enu = geodetic_to_enu(np.array([38.3995, 37.3995]), np.array([-122.108, -122.0]), np.array([12.0, 12.0]),
                          origin)
    assert enu[0, 1] == pytest.approx(110_990, rel=1e-4)
    phi = math.radians(origin[0])
    n_rad = WGS84_A_M / math.sqrt(1 - WGS84_F * (2 - WGS84_F) * math.sin(phi) ** 2)
    x = math.radians(0.108) * n_rad * math.cos(phi)
    assert enu[1, 0] == pytest.approx(x, rel=1e-5)
    assert enu[1, 1] == pytest.approx(x**2 * math.tan(phi) / (2 * n_rad), rel=1e-2)


# ----------------------------------------------------------------------------------------- round trip


@pytest.fixture(scope="module")
def roundtrip(vehicle, tmp_path_factory):
    road = generate_road("train", seed=7, length_m=400.0)
    sim = simulate_drive(road, VehicleParams.from_dict(vehicle.constants), "normal", duration_s=20.0, seed=3)
    out = tmp_path_factory.mktemp("rt") / "drive"
    write_udacity_drive(sim, out, camera=CameraParams(width=64, height=48), seed=4)
    df, rep = udacity_timeline(out, vehicle, rate_hz=RATE_HZ)
    return sim, out, df, rep


def truth_at(sim, col, t_ns):
    tt = sim.truth["t_ns"].to_numpy()
    return np.interp((t_ns - tt[0]) / 1e9, (tt - tt[0]) / 1e9, sim.truth[col].to_numpy())


def interp_bound(sim, col: str, gap_ns: float) -> float:
    """Worst error of linearly interpolating the (piecewise-linear) truth between samples `gap_ns` apart:
    each slope change |d2| inside the gap adds at most |d2| / dt * gap / 4; at most gap/dt + 1 of them."""
    v = sim.truth[col].to_numpy()
    d2 = np.abs(np.diff(v, 2)).max()
    dt_ns = 1e7
    return (gap_ns / dt_ns + 1) * d2 * (gap_ns / dt_ns) / 4


def max_gap(out: Path, name: str) -> float:
    return float(np.diff(pl.read_csv(out / name)["timestamp"].to_numpy()).max())


def test_round_trip_speed_and_steering(roundtrip):
    """Bound: half a CAN count + float32 rounding + linear-interpolation error of the 50 Hz samples."""
    sim, out, df, _ = roundtrip
    g = df["t_ns"].to_numpy()
    gap = max_gap(out, "steering.csv")
    for col, tcol, step in (("speed_mps", "speed_mps", SPEED_STEP_MPS),
                            ("steer_rad", "steering_wheel_angle_rad", ANGLE_STEP_RAD)):
        truth = truth_at(sim, tcol, g)
        bound = step / 2 + 6e-8 * np.abs(truth).max() + interp_bound(sim, tcol, gap)
        err = np.abs(df[col].to_numpy() - truth).max()
        assert err <= bound, (col, err, bound)
        assert bound < 3 * step  # the bound itself is tight: a few CAN counts
    assert df.height == pytest.approx(20.0 * RATE_HZ, abs=2)
    assert df["segment"].unique().to_list() == [0]
    assert df["wheel_speed_fl_mps"].null_count() == df.height


def test_round_trip_pedals(roundtrip):
    sim, out, df, rep = roundtrip
    g = df["t_ns"].to_numpy()
    thr = np.clip(truth_at(sim, "throttle", g), 0, 1)
    span = THROTTLE_PEDAL_RANGE[1] - THROTTLE_PEDAL_RANGE[0]
    bound = (1.5 / PEDAL_STEPS + 1e-7) / span + interp_bound(sim, "throttle", max_gap(out, "throttle.csv"))
    assert np.abs(df["throttle"].to_numpy() - thr).max() <= bound
    brk = np.clip(truth_at(sim, "brake_pressure_pa", g) / BRAKE_FULL_PEDAL_PA, 0, 1)
    span = BRAKE_PEDAL_RANGE[1] - BRAKE_PEDAL_RANGE[0]
    bound = ((1.5 / PEDAL_STEPS + 1e-7) / span
             + interp_bound(sim, "brake_pressure_pa", max_gap(out, "brake.csv")) / BRAKE_FULL_PEDAL_PA)
    assert np.abs(df["brake"].to_numpy() - brk).max() <= bound
    assert df["brake"].max() > 0.05 and df["throttle"].max() > 0.1
    assert rep.clipped["throttle"] == 0 and rep.clipped["brake"] == 0  # exported pedals stay inside the range


def test_round_trip_frames_are_the_nearest_camera_rows(roundtrip):
    _, out, df, rep = roundtrip
    cam_t = pl.read_csv(out / "camera.csv")["timestamp"].to_numpy()
    g, f = df["t_ns"].to_numpy(), df["frame"].to_numpy()
    assert df["frame"].null_count() == 0
    nearest = np.abs(g[:, None] - cam_t[None, :]).argmin(axis=1)  # brute force
    assert np.array_equal(f, nearest)
    assert rep.frames_given == cam_t.size


def test_round_trip_pose(roundtrip):
    """x/y: the CG track relative to the first fix; bound = chord error of 1 Hz fixes (|a| T^2 / 8) +
    the 1/3e6 deg GPS resolution. yaw: course over ground vs body yaw (sideslip + chord), where moving."""
    sim, out, df, rep = roundtrip
    tg = pl.read_csv(out / "gps.csv")["timestamp"].to_numpy()
    g = df["t_ns"].to_numpy()
    x, y = df["x_m"].to_numpy(), df["y_m"].to_numpy()
    known = ~np.isnan(x)
    inside = (g >= tg[0]) & (g <= tg[-1])
    assert np.array_equal(known, inside)  # interpolated between fixes, never extrapolated
    x0, y0 = truth_at(sim, "x_m", tg[:1])[0], truth_at(sim, "y_m", tg[:1])[0]
    ax = np.diff(sim.truth["x_m"].to_numpy(), 2) / 1e-4
    ay = np.diff(sim.truth["y_m"].to_numpy(), 2) / 1e-4
    gap_s = np.diff(tg).max() / 1e9
    bound = np.hypot(ax, ay).max() * gap_s**2 / 8 + 0.05
    err = np.hypot(x[known] - (truth_at(sim, "x_m", g[known]) - x0),
                   y[known] - (truth_at(sim, "y_m", g[known]) - y0))
    assert err.max() <= bound, (err.max(), bound)
    yaw = df["yaw_rad"].to_numpy()
    moving = ~np.isnan(yaw) & (truth_at(sim, "speed_mps", g) > 3.0)
    assert moving.sum() > 100
    dyaw = np.angle(np.exp(1j * (yaw[moving] - truth_at(sim, "yaw_rad", g[moving]))))
    assert np.abs(dyaw).max() < 0.1
    assert rep.pose_coverage is not None and rep.pose_coverage > 0.8


# ------------------------------------------------------------------------------------------- frames


def test_frames_to_shards_with_a_deleted_and_a_truncated_jpeg(roundtrip, tmp_path):
    _, out, df, _ = roundtrip
    drive = tmp_path / "drive"
    shutil.copytree(out, drive)
    cam = pl.read_csv(drive / "camera.csv")  # independent parser: polars' CSV reader
    n = cam.height
    gone, cut = 5, 17
    (drive / cam["filename"][gone]).unlink()
    jpg = drive / cam["filename"][cut]
    data = jpg.read_bytes()
    jpg.write_bytes(data[: len(data) // 2])
    index, rep = udacity_frames(drive, tmp_path / "shards", shard_frames=64)
    assert (rep["frames_expected"], rep["frames_decoded"], rep["dropped"]) == (n, n - 2, 2)
    assert rep["dropped_ranges"] == [[gone, gone], [cut, cut]]
    assert ([(d["frame"], d["reason"]) for d in rep["dropped_frames"]]
            == [(gone, "missing"), (cut, "truncated")])
    vq = video_quality(rep)
    assert vq["dropped"] == 2 and vq["dropped_ranges"] == [[gone, gone], [cut, cut]]
    assert vq["decoded_fraction"] == pytest.approx((n - 2) / n) and vq["size"] == [64, 48]
    assert rep["fps"] == pytest.approx(20.0, rel=0.01) and rep["out_of_order"] == 0

    shards = open_frame_shards(tmp_path / "shards")
    want = np.setdiff1d(np.arange(n), [gone, cut])
    assert np.array_equal(shards.frames, want) and index.n_frames == n - 2
    assert len(index.shard_files) == -(-(n - 2) // 64)
    assert np.array_equal(shards.t_ns(want), cam["timestamp"].to_numpy()[want])
    pick = np.array([0, gone - 1, gone + 1, cut + 1, n - 1])
    for k, img in zip(pick, shards.get(pick), strict=True):
        assert np.array_equal(img, cv2.imread(str(drive / cam["filename"][int(k)]), cv2.IMREAD_COLOR)), k
    with pytest.raises(KeyError):
        shards.get([gone])
    assert shards.meta["video"]["dropped"] == 2 and shards.meta["camera"] == "center_camera"
    # the timeline's `frame` column addresses the same frames
    used = np.unique(df["frame"].drop_nulls().to_numpy())
    ok = used[~np.isin(used, [gone, cut])]
    assert np.array_equal(shards.t_ns(ok), cam["timestamp"].to_numpy()[ok])

    small, _ = udacity_frames(drive, tmp_path / "small", size=(32, 24))
    ref = cv2.resize(cv2.imread(str(drive / cam["filename"][3])), (32, 24), interpolation=cv2.INTER_AREA)
    assert (small.width, small.height) == (32, 24)
    assert np.array_equal(open_frame_shards(tmp_path / "small").get([3])[0], ref)


def test_frames_of_one_camera_among_several_keep_their_camera_csv_rows(roundtrip, tmp_path):
    _, out, _, _ = roundtrip
    drive = tmp_path / "drive"
    shutil.copytree(out, drive)
    cam = pl.read_csv(drive / "camera.csv").head(6)
    (drive / "center" / "junk.jpg").write_text("not an image")
    left = cam.with_columns(pl.lit("left_camera").alias("frame_id"))
    rows = pl.concat([left, cam]).with_columns(pl.Series("order", [*range(0, 12, 2), *range(1, 12, 2)]))
    rows = rows.sort("order").drop("order")  # left, center, left, center, ...
    rows = rows.with_columns(pl.when(pl.int_range(pl.len()) == 7).then(pl.lit("center/junk.jpg"))
                             .otherwise(pl.col("filename")).alias("filename"))
    rows.write_csv(drive / "camera.csv")
    index, rep = udacity_frames(drive, tmp_path / "shards", workers=2)
    assert np.array_equal(index.table["frame"].to_numpy(), [1, 3, 5, 9, 11])  # row 7 is not a JPEG
    assert rep["dropped_ranges"] == [[7, 7]] and rep["dropped_frames"][0]["reason"] == "not a JPEG"
    _, rep_left = udacity_frames(drive, tmp_path / "left", camera="left_camera")
    assert rep_left["dropped"] == 0 and rep_left["frames_decoded"] == 6
    with pytest.raises(UdacityFormatError, match=r"no rows of camera 'right_camera'.*'center_camera'"):
        udacity_frames(drive, tmp_path / "r", camera="right_camera")
    with pytest.raises(UdacityFormatError, match="missing camera.csv"):
        udacity_frames(tmp_path / "nothing", tmp_path / "x")
