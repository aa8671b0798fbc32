"""The simulated testbed's raw files, checked against the simulator's truth and against physics/format truth.

One short drive is simulated and recorded once per module; the project's own reader and decoder read
it back the way every later stage does, and the values must equal the truth within the DBC's
quantisation (plus the interpolation error, where the timeline resamples).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import cantools
import numpy as np
import polars as pl
import pytest

from pipeline.dbc import decode_frames
from pipeline.frames.read import read_frames
from pipeline.ingest.drive import decode_drive
from pipeline.ingest.inspect import frame_stats
from pipeline.sim.recorder import DriveSpec, RecordingParams, simulate_and_record
from pipeline.timeline.drive import timeline_drive
from pipeline.vehicle.signal_map import load_vehicle
from pipeline.video.codec import read_frame_index, read_video

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = load_vehicle(ROOT / "dbc/kia_soul_ev/vehicle.yaml")
DB = cantools.database.load_file(ROOT / "dbc/kia_soul_ev/kia_soul_ev.dbc")
SPEC = DriveSpec(scenario="train", seed=5, duration_s=40.0, start_utc="2021-03-04T05:06:07Z", length_m=800.0)
REC = RecordingParams(camera={"width": 96, "height": 48}, drop_rate=0.002, corrupt_rate=0.002)


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("sim") / "d1"
    meta = simulate_and_record("d1", SPEC, VEHICLE, REC, out, dataset="kia")
    return out, meta


@pytest.fixture(scope="module")
def decoded(drive):
    frames, report = read_frames(drive[0] / "can.log")
    return frames, report, decode_frames(frames, {"*": DB})


def _truth_at(truth: pl.DataFrame, col: str, t_ns: np.ndarray) -> np.ndarray:
    t = truth["t_ns"].to_numpy()
    return np.interp((t_ns - t[0]).astype(float), (t - t[0]).astype(float), truth[col].to_numpy())


def test_files_and_start_time(drive):
    out, meta = drive
    assert {p.name for p in out.iterdir()} == {"can.log", "front.mp4", "front.frames.csv", "gnss.csv",
                                               "meta.yaml", "truth.parquet"}
    first = out.joinpath("can.log").read_text().split("\n", 1)[0]
    # 2021-03-04T05:06:07Z is 1614834367 s after the epoch; the first frame is within one period of it
    assert first.startswith("(16148343")
    assert meta["start_epoch_ns"] == 1_614_834_367_000_000_000


@pytest.mark.parametrize(
    ("message", "signal", "truth_col", "to_dbc_unit"),
    [
        ("WHEEL_SPEEDS", "WHEEL_SPEED_FL", "wheel_speed_fl_mps", 3.6),
        ("WHEEL_SPEEDS", "WHEEL_SPEED_RR", "wheel_speed_rr_mps", 3.6),
        ("SAS11", "SAS_Angle", "steering_wheel_angle_rad", 180 / math.pi),
        ("ESP12", "CYL_PRES", "brake_pressure_pa", 1e-5),
        ("ESP12", "YAW_RATE", "yaw_rate_radps", 180 / math.pi),
        ("MDPS12", "CR_Mdps_StrColTq", "steering_torque_nm", 1.0),
        ("E_EMS11", "Accel_Pedal_Pos", "throttle", 254.0),
    ],
)
def test_decoded_log_reproduces_truth_within_quantisation(drive, decoded, message, signal, truth_col,
                                                          to_dbc_unit):
    truth = pl.read_parquet(drive[0] / "truth.parquet")
    table = decoded[2].tables[message]
    sig = DB.get_message_by_name(message).get_signal_by_name(signal)
    t = table["t_ns"].to_numpy()
    expected = _truth_at(truth, truth_col, t) * to_dbc_unit
    lo, hi = sig.minimum, sig.maximum
    expected = np.clip(expected, lo, hi)
    # a value is rounded to the nearest raw step; the log keeps whole microseconds while the sampler used
    # the ns frame time, so the signal may also move by max|df/dt| x 1 us
    v = truth[truth_col].to_numpy() * to_dbc_unit
    slope = np.abs(np.diff(v)).max() / float(np.diff(truth["t_s"].to_numpy()).min())
    err = np.abs(table[signal].to_numpy() - expected)
    assert len(t) > 0.9 * SPEC.duration_s * 1000 / DB.get_message_by_name(message).cycle_time
    assert err.max() <= sig.scale / 2 + slope * 1e-6 + 1e-9


def test_faults_are_counted_exactly(drive, decoded):
    meta = drive[1]["can"]
    frames, report, _ = decoded
    assert report.bad == meta["lines_corrupted"] > 0
    assert sorted(report.bad_lines) == sorted(meta["corrupted_line_numbers"])
    assert len(frames) == meta["lines_written"] - meta["lines_corrupted"]
    assert meta["frames_generated"] - meta["frames_dropped"] == meta["lines_written"]


def test_ids_and_rates_match_the_dbc(decoded):
    frames, _, result = decoded
    names = {(m.name): m for m in DB.messages}
    stats = frame_stats(frames, {("can0", m.frame_id): m.name for m in DB.messages}
                        | {("can1", m.frame_id): m.name for m in DB.messages})
    for row in stats.filter(pl.col("message") != "unknown").iter_rows(named=True):
        nominal = 1000.0 / names[row["message"]].cycle_time
        assert row["rate_hz"] == pytest.approx(nominal, rel=0.01), row
    buses = dict(zip(stats["message"], stats["bus"], strict=False))
    assert buses["SAS11"] == "can0" and buses["STEERING_REPORT"] == "can1"
    assert set(result.tables) == {"SAS11", "WHEEL_SPEEDS", "ESP12", "MDPS12", "E_EMS11", "BRAKE_REPORT",
                                  "STEERING_REPORT", "THROTTLE_REPORT"}
    # OSCC report frames carry the magic bytes 0x05 0xCC
    osc = frames.filter(pl.col("bus") == "can1")["data"].to_list()
    assert all(d[:2] == b"\x05\xcc" for d in osc)


def test_camera_index_matches_decoded_video(drive):
    out, meta = drive
    index = read_frame_index(out / "front.frames.csv")
    stream = read_video(out / "front.mp4", expect_frames=index.height)
    shapes = {f.shape for _, f in stream}
    assert stream.report.frames_decoded == index.height == meta["camera"]["frames"]
    assert shapes == {(48, 96, 3)}
    dt = np.diff(index["t_ns"].to_numpy()) / 1e9
    assert np.median(dt) == pytest.approx(1 / REC.camera_hz, rel=0.01)


def test_gnss_pose_follows_truth(drive):
    out, _ = drive
    g = pl.read_csv(out / "gnss.csv")
    truth = pl.read_parquet(out / "truth.parquet")
    t = g["t_ns"].to_numpy()
    ex = g["x_m"].to_numpy() - _truth_at(truth, "x_m", t)
    assert np.std(ex) == pytest.approx(REC.gnss_noise_m, rel=0.3)
    # local plane -> WGS84: 1 deg of latitude is ~111.32 km
    dy = (g["lat_deg"].to_numpy() - REC.origin_lat_deg) * 111_319.5
    assert np.abs(dy - g["y_m"].to_numpy()).max() < 0.05


def test_same_seed_gives_identical_files(drive, tmp_path):
    again = tmp_path / "d1"
    simulate_and_record("d1", SPEC, VEHICLE, REC, again, dataset="kia")
    for p in sorted(drive[0].iterdir()):
        assert (hashlib.sha256(p.read_bytes()).hexdigest()
                == hashlib.sha256((again / p.name).read_bytes()).hexdigest()), p.name


def test_timeline_matches_truth_within_quantisation_plus_interpolation(drive, tmp_path):
    out, _ = drive
    dec, tl = tmp_path / "dec", tmp_path / "tl"
    decode_drive(out, VEHICLE, dec)
    rep = timeline_drive(dec, out, VEHICLE, tl, rate_hz=50.0, frame_tol_s=0.025, pose_stale_s=0.5, drive="d1")
    df = pl.read_parquet(tl / "part.parquet")
    truth = pl.read_parquet(out / "truth.parquet")
    t = df["t_ns"].to_numpy()
    assert rep["segments"] >= 1 and df.height > 0.9 * SPEC.duration_s * 50

    def bound(col: str, step_si: float, period_s: float) -> float:
        # |linear interpolation error| <= h^2/8 max|f''| (h: the longest sample interval, jitter included),
        # plus half a quantisation step carried by each of the two bracketing samples
        v = truth[col].to_numpy()
        dt = float(np.diff(truth["t_s"].to_numpy()).mean())
        f2 = np.abs(np.diff(v, 2)).max() / dt**2
        h = 2 * period_s  # one frame lost and jitter: the longest gap the staleness limit lets through
        return h**2 / 8 * f2 + step_si / 2 + 1e-9

    wheels = [f"wheel_speed_{w}_mps" for w in ("fl", "fr", "rl", "rr")]
    true_speed = np.mean([_truth_at(truth, c, t) for c in wheels], axis=0)
    b_speed = max(bound(c, 0.03125 / 3.6, 0.02) for c in wheels)
    assert np.abs(df["speed_mps"].to_numpy() - true_speed).max() <= b_speed
    true_steer = _truth_at(truth, "steering_wheel_angle_rad", t)
    b_steer = bound("steering_wheel_angle_rad", 0.1 * math.pi / 180, 0.01)
    assert np.abs(df["steer_rad"].to_numpy() - true_steer).max() <= b_steer
    # the bounds are tight enough to mean something: a 1 % scale error on speed would break them
    assert np.abs(1.01 * df["speed_mps"].to_numpy() - true_speed).max() > b_speed
    # camera frames are joined: each row's frame time is within the tolerance
    frames = read_frame_index(out / "front.frames.csv")
    joined = df.drop_nulls("frame")
    ft = dict(zip(frames["frame"].to_list(), frames["t_ns"].to_list(), strict=True))
    gap = np.abs(joined["t_ns"].to_numpy() - np.array([ft[f] for f in joined["frame"].to_list()]))
    assert joined.height > 0.9 * frames.height and gap.max() <= 25_000_000


def test_quality_report_counts_exactly_the_injected_drops(tmp_path):
    from pipeline.quality import can_quality

    rec = RecordingParams(camera={"width": 32, "height": 16}, drop_rate=0.01, corrupt_rate=0.0)
    spec = DriveSpec(scenario="test", seed=3, duration_s=30.0, start_utc="2021-03-04T05:06:07Z",
                     length_m=600.0)
    meta = simulate_and_record("q", spec, VEHICLE, rec, tmp_path / "q", dataset="kia")
    frames, report = read_frames(tmp_path / "q" / "can.log")
    q = can_quality(frames, report, {"*": DB})
    lost = {f"{r['bus']}:{r['id']:03X}": r["counter"]["frames_lost"] for r in q["ids"] if r["counter"]}
    injected = meta["can"]["dropped_per_id"]
    # every message with a rolling counter (SAS11, ESP12, MDPS12) shows exactly the frames the recorder
    # dropped
    assert set(lost) == {"can0:2B0", "can0:220", "can0:251"}
    assert all(lost[k] == injected.get(k, 0) for k in lost), (lost, injected)
    assert sum(lost.values()) > 0
    assert q["totals"]["checksum_failures"] == 0 and q["totals"]["magic_mismatches"] == 0
