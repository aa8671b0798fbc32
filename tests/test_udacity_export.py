"""Simulated drive -> Udacity export folder: format checked against the real fixture and bagdump's columns,
values against independent numpy interpolation of the simulator truth, JPEGs decoded, bytes reproducible."""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import cv2
import numpy as np
import polars as pl
import pytest

from pipeline.sim.camera import CameraParams
from pipeline.sim.road import generate_road
from pipeline.sim.simulate import simulate_drive
from pipeline.sim.udacity_export import (
    ANGLE_STEP_RAD,
    BRAKE_FULL_PEDAL_PA,
    PEDAL_STEPS,
    SPEED_STEP_MPS,
    TORQUE_STEP_NM,
    steering_fields,
    write_udacity_drive,
)
from pipeline.sim.vehicle import VehicleParams
from pipeline.udacity.format import py2_float_str
from pipeline.vehicle.signal_map import load_vehicle

REPO = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "udacity" / "steering.csv"
CAM = CameraParams(width=128, height=96)
DURATION_S = 20.0
# headers as written by rwightman/udacity-driving-reader script/bagdump.py (last version, no seq column)
BAGDUMP_HEADERS = {
    "steering.csv": "timestamp,angle,torque,speed",
    "throttle.csv": "timestamp,throttle_input",
    "brake.csv": "timestamp,brake_input",
    "gear.csv": "timestamp,gear_state,gear_cmd",
    "imu.csv": "timestamp,ax,ay,az",
    "gps.csv": "timestamp,status,service,lat,long,alt",
    "camera.csv": "timestamp,width,height,frame_id,filename",
    "interpolated.csv": "index,timestamp,width,height,frame_id,filename,angle,torque,speed,lat,long,alt",
}


@pytest.fixture(scope="module")
def sim():
    vehicle = load_vehicle(REPO / "dbc" / "lincoln_mkz" / "vehicle.yaml")
    road = generate_road("train", seed=7, length_m=400.0)
    return simulate_drive(road, VehicleParams.from_dict(vehicle.constants), "normal", duration_s=DURATION_S,
                          seed=3)


@pytest.fixture(scope="module")
def export(sim, tmp_path_factory):
    out = tmp_path_factory.mktemp("udacity") / "drive"
    summary = write_udacity_drive(sim, out, camera=CAM, lighting="shadows", seed=11)
    return out, summary


def rows(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as fh:
        r = list(csv.reader(fh))
    return r[0], r[1:]


def truth_at(sim, col: str, t_ns: np.ndarray) -> np.ndarray:
    tt = sim.truth["t_ns"].to_numpy()
    return np.interp((t_ns - tt[0]) / 1e9, (tt - tt[0]) / 1e9, sim.truth[col].to_numpy())


# ------------------------------------------------------------------------------------------ format


def test_every_file_has_bagdumps_header(export):
    out, _ = export
    for name, header in BAGDUMP_HEADERS.items():
        assert (out / name).read_text().split("\n", 1)[0] == header, name
        assert (out / name).read_text().endswith("\n")


def test_steering_header_and_dtypes_equal_the_real_fixture(export):
    if not FIXTURE.is_file():
        pytest.skip("shared fixtures not available")
    out, _ = export
    assert (out / "steering.csv").read_text().split("\n", 1)[0] == FIXTURE.read_text().split("\n", 1)[0]
    real = pl.read_csv(FIXTURE)
    ours = pl.read_csv(out / "steering.csv")
    assert ours.schema == real.schema
    assert dict(ours.schema) == {"timestamp": pl.Int64, "angle": pl.Float64, "torque": pl.Float64,
                                 "speed": pl.Float64}


def test_float_text_rule_reproduces_the_real_fixture_text():
    """py2_float_str must print the real file's values exactly as bagdump (Python 2 + pandas) did."""
    if not FIXTURE.is_file():
        pytest.skip("shared fixtures not available")
    _, body = rows(FIXTURE)
    for j in (1, 2, 3):
        text = np.array([r[j] for r in body])
        assert (py2_float_str(text.astype(np.float64)) == text).all()


def test_quantisation_matches_the_real_driver_values():
    """Real angle/torque/speed are float32 of whole CAN counts (0.1 deg, 0.0625 N.m, 0.01 km/h):
    re-quantising them with the exporter's rule must give the same float32 values back."""
    if not FIXTURE.is_file():
        pytest.skip("shared fixtures not available")
    real = np.loadtxt(FIXTURE, delimiter=",", skiprows=1, usecols=(1, 2, 3))
    a, t, s = steering_fields(real[:, 0], real[:, 1], real[:, 2], quantise=True)
    assert np.array_equal(a, real[:, 0].astype(np.float32))
    assert np.array_equal(t, real[:, 1].astype(np.float32))
    assert np.array_equal(s, real[:, 2].astype(np.float32))
    # and the counts really are whole (independent of the exporter)
    for v, step in ((real[:, 0], ANGLE_STEP_RAD), (real[:, 1], TORQUE_STEP_NM), (real[:, 2], SPEED_STEP_MPS)):
        assert np.abs(v / step - np.rint(v / step)).max() < 1e-3


def test_our_float_text_looks_like_the_real_files(export):
    out, _ = export
    _, body = rows(out / "steering.csv")
    pat = re.compile(r"^-?\d+\.\d+$|^-?\d(\.\d+)?e[-+]\d+$")
    for r in body:
        assert r[0].isdigit() and len(r[0]) == 19
        for v in r[1:]:
            assert pat.match(v), v
            assert len(v.lstrip("-").replace(".", "").lstrip("0")) <= 12, v  # 12 significant digits at most
            assert v != "-0.0"


def test_stream_rates_and_jitter(export):
    out, summary = export
    for name, hz in (("steering.csv", 50.0), ("throttle.csv", 50.0), ("brake.csv", 50.0), ("imu.csv", 100.0),
                     ("gps.csv", 1.0), ("camera.csv", 20.0)):
        t = pl.read_csv(out / name)["timestamp"].to_numpy()
        assert abs(t.size - DURATION_S * hz) <= 2, name
        d = np.diff(t)
        assert (d > 0).all()
        assert np.median(d) == pytest.approx(1e9 / hz, rel=0.01), name
        assert d.std() < 0.5e-3 * 1e9, name  # ~70 us jitter, as on the real steering.csv
    assert summary["steering"]["rows"] == pl.read_csv(out / "steering.csv").height


def test_camera_rows_match_decodable_jpgs(export):
    out, summary = export
    cam = pl.read_csv(out / "camera.csv")
    jpgs = sorted(p.name for p in (out / "center").iterdir())
    assert cam.height == len(jpgs) == summary["camera"]["rows"]
    assert cam["filename"].to_list() == [f"center/{t}.jpg" for t in cam["timestamp"].to_list()]
    assert sorted(Path(f).name for f in cam["filename"].to_list()) == jpgs
    assert set(cam["frame_id"].to_list()) == {"center_camera"}
    assert set(cam["width"].to_list()) == {CAM.width} and set(cam["height"].to_list()) == {CAM.height}
    for f in cam["filename"].to_list()[::40]:
        img = cv2.imread(str(out / f), cv2.IMREAD_COLOR)
        assert img is not None and img.shape == (CAM.height, CAM.width, 3)
        assert (out / f).read_bytes()[:2] == b"\xff\xd8"  # JPEG SOI


def test_interpolated_equals_independent_numpy_interpolation(export):
    out, _ = export
    st = np.loadtxt(out / "steering.csv", delimiter=",", skiprows=1, dtype=np.float64)
    st_t = np.loadtxt(out / "steering.csv", delimiter=",", skiprows=1, usecols=0, dtype=np.int64)
    gp = np.loadtxt(out / "gps.csv", delimiter=",", skiprows=1, usecols=(3, 4, 5))
    gp_t = np.loadtxt(out / "gps.csv", delimiter=",", skiprows=1, usecols=0, dtype=np.int64)
    header, body = rows(out / "interpolated.csv")
    cam = pl.read_csv(out / "camera.csv")
    t = np.array([int(r[1]) for r in body])
    assert np.array_equal(t, cam["timestamp"].to_numpy())
    assert [r[5] for r in body] == cam["filename"].to_list()
    # the pandas datetime index column is the same instant
    idx = np.array([np.datetime64(r[0].replace(" ", "T"), "ns").astype(np.int64) for r in body])
    assert np.array_equal(idx, t)
    vals = np.array([[float(x) for x in r[6:]] for r in body])
    ref = t[0]

    def expect(ts, v):
        # holds the last value after the end
        e = np.interp((t - ref).astype(float), (ts - ref).astype(float), v)
        e[t < ts[0]] = 0.0  # bagdump: fillna(0.0) before the first sample
        return e

    for j, col in enumerate((1, 2, 3)):
        np.testing.assert_allclose(vals[:, j], expect(st_t, st[:, col]), rtol=1e-11, atol=1e-13)
    for j in range(3):
        np.testing.assert_allclose(vals[:, 3 + j], expect(gp_t, gp[:, j]), rtol=1e-11, atol=1e-13)
    assert (vals[t < gp_t[0], 3] == 0.0).all() and (t < gp_t[0]).any()  # the real files' leading zeros


# ------------------------------------------------------------------------------------------ values


def test_steering_values_are_the_truth_at_their_timestamps(sim, export):
    out, _ = export
    t = np.loadtxt(out / "steering.csv", delimiter=",", skiprows=1, usecols=0, dtype=np.int64)
    v = np.loadtxt(out / "steering.csv", delimiter=",", skiprows=1, usecols=(1, 2, 3))
    for j, (col, step) in enumerate((("steering_wheel_angle_rad", ANGLE_STEP_RAD),
                                     ("steering_torque_nm", TORQUE_STEP_NM), ("speed_mps", SPEED_STEP_MPS))):
        truth = truth_at(sim, col, t)
        err = np.abs(v[:, j] - truth)
        assert err.max() <= step / 2 + 1e-6 * (1 + np.abs(truth).max()), col  # half a count + float32


# counts start at the first count >= 0.15: <= 0.75 + 0.5 count off the nominal map
PEDAL_TOL = 1.5 / PEDAL_STEPS + 1e-7


def test_pedal_mapping(sim, export):
    out, _ = export
    t = np.loadtxt(out / "throttle.csv", delimiter=",", skiprows=1, usecols=0, dtype=np.int64)
    thr = np.loadtxt(out / "throttle.csv", delimiter=",", skiprows=1, usecols=1)
    np.testing.assert_allclose(thr, 0.15 + 0.65 * np.clip(truth_at(sim, "throttle", t), 0, 1), atol=PEDAL_TOL)
    t = np.loadtxt(out / "brake.csv", delimiter=",", skiprows=1, usecols=0, dtype=np.int64)
    brk = np.loadtxt(out / "brake.csv", delimiter=",", skiprows=1, usecols=1)
    p = truth_at(sim, "brake_pressure_pa", t)
    np.testing.assert_allclose(brk, 0.15 + 0.35 * np.clip(p / BRAKE_FULL_PEDAL_PA, 0, 1), atol=PEDAL_TOL)
    assert brk.max() > 0.16 and thr.max() > 0.2  # the drive brakes and accelerates
    assert thr.min() >= 0.15 and brk.min() >= 0.15 and thr.max() <= 0.80 and brk.max() <= 0.50


def test_gps_fixes_follow_the_cg_track(sim, export):
    """lat/long back to metres with the local radii of curvature (independent small-area formula)."""
    out, summary = export
    t = np.loadtxt(out / "gps.csv", delimiter=",", skiprows=1, usecols=0, dtype=np.int64)
    g = np.loadtxt(out / "gps.csv", delimiter=",", skiprows=1, usecols=(1, 2, 3, 4, 5))
    assert (g[:, 0] == 0).all() and (g[:, 1] == 1).all()  # STATUS_FIX, SERVICE_GPS
    lat0, lon0, _ = summary["gps"]["origin_lat_lon_alt"]
    a, e2 = 6378137.0, 6.69437999014e-3
    phi = math.radians(lat0)
    m_rad = a * (1 - e2) / (1 - e2 * math.sin(phi) ** 2) ** 1.5
    n_rad = a / math.sqrt(1 - e2 * math.sin(phi) ** 2)
    north = np.radians(g[:, 2] - lat0) * m_rad
    east = np.radians(g[:, 3] - lon0) * n_rad * math.cos(phi)
    assert np.abs(east - truth_at(sim, "x_m", t)).max() < 0.1
    assert np.abs(north - truth_at(sim, "y_m", t)).max() < 0.1
    assert np.ptp(east) > 50.0  # the car went somewhere


# ---------------------------------------------------------------------------------- determinism, atomic


def test_same_seed_gives_identical_bytes_and_replaces_atomically(sim, export, tmp_path):
    out, _ = export
    again = tmp_path / "drive"
    again.mkdir()
    (again / "stale.txt").write_text("from an older export")
    write_udacity_drive(sim, again, camera=CAM, lighting="shadows", seed=11)
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    files2 = sorted(str(p.relative_to(again)) for p in again.rglob("*") if p.is_file())
    assert files == files2 and "stale.txt" not in files2
    for f in files:
        assert (out / f).read_bytes() == (again / f).read_bytes(), f
    assert [p.name for p in tmp_path.iterdir()] == ["drive"]  # no temp or old directories left behind


def test_another_seed_changes_the_stamps(sim, tmp_path):
    a = write_udacity_drive(sim, tmp_path / "a", camera=CameraParams(width=32, height=24), seed=1,
                            camera_hz=2.0)
    b = write_udacity_drive(sim, tmp_path / "b", camera=CameraParams(width=32, height=24), seed=2,
                            camera_hz=2.0)
    assert a["steering"]["rows"] > 0 and b["camera"]["rows"] == 40
    assert (tmp_path / "a" / "steering.csv").read_bytes() != (tmp_path / "b" / "steering.csv").read_bytes()


def test_bad_arguments_are_refused_before_writing(sim, tmp_path):
    with pytest.raises(ValueError, match="jpeg_quality"):
        write_udacity_drive(sim, tmp_path / "x", camera=CAM, jpeg_quality=101)
    with pytest.raises(ValueError, match="rate"):
        write_udacity_drive(sim, tmp_path / "x", camera=CAM, steering_hz=0.0)
    assert list(tmp_path.iterdir()) == []


def test_interpolated_matches_bagdumps_pandas_pipeline(export):
    """Oracle: bagdump's own pandas recipe (outer merge of camera, steering, gps on the datetime index,
    interpolate(method='time'), camera rows, fillna(0)) run on our camera/steering/gps CSVs. pandas
    weighs on float64 epoch ns (256 ns resolution), the exporter on exact int64 differences, hence the
    small tolerance on the interpolated values; everything else must be identical."""
    pd = pytest.importorskip("pandas")
    out, _ = export
    frames = []
    for name in ("camera.csv", "steering.csv", "gps.csv"):
        df = pd.read_csv(out / name)
        df.index = pd.DatetimeIndex(pd.to_datetime(df.pop("timestamp")), name="index")
        frames.append(df)
    merged = frames[0].join(frames[1], how="outer").join(frames[2], how="outer")
    num = merged.select_dtypes("number").columns
    merged[num] = merged[num].interpolate(method="time")
    ref = merged.loc[frames[0].index].copy()
    ref[num] = ref[num].fillna(0.0)
    ref_text = ref.to_csv(header=True).splitlines()
    ours = pd.read_csv(out / "interpolated.csv")
    assert [line.split(",")[0] for line in ref_text] == [line.split(",")[0] for line in
                                                         (out / "interpolated.csv").read_text().splitlines()]
    assert (ours["timestamp"].to_numpy() == ref.index.asi8).all()
    for c in ("width", "height", "frame_id", "filename"):
        assert (ours[c].to_numpy() == ref[c].to_numpy()).all(), c
    for c, tol in (("angle", 1e-5), ("torque", 1e-5), ("speed", 1e-5), ("lat", 1e-9), ("long", 1e-9),
                   ("alt", 1e-6)):
        np.testing.assert_allclose(ours[c].to_numpy(), ref[c].to_numpy(), rtol=0, atol=tol, err_msg=c)
