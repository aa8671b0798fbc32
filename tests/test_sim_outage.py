"""A CAN logging outage in a simulated drive (`simulate.kia.<drive>.outages`), end to end.

One short kia drive with a 0.8 s outage (longer than the vehicle map's 0.1 s staleness limit) is simulated
once per module and taken through the functions the stages call (decode_drive, timeline_drive,
windows_dataset): the log has no frame inside the outage and frames on both sides, meta.yaml records it,
the timeline has two segments with the gap where the outage was, and no window spans the gap.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import yaml

from pipeline.dataset.build import windows_dataset
from pipeline.frames.read import read_frames
from pipeline.ingest.drive import decode_drive
from pipeline.sim.recorder import CanOutage, DriveSpec, RecordingParams, simulate_and_record, simulate_udacity
from pipeline.timeline.drive import timeline_drive
from pipeline.vehicle.signal_map import load_vehicle

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = load_vehicle(ROOT / "dbc/kia_soul_ev")
START_S, DURATION_S = 8.0, 0.8
SPEC = DriveSpec.from_dict("o1", {"scenario": "train", "seed": 7, "duration_s": 20.0, "length_m": 500.0,
                                  "start_utc": "2021-03-04T05:06:07Z",
                                  "outages": [{"start_s": START_S, "duration_s": DURATION_S}]})
REC = RecordingParams(camera={"width": 32, "height": 16})
RATE_HZ, LENGTH, STRIDE = 50.0, 50, 10  # params.yaml timeline.rate_hz, windows.length / stride
STEP_NS = int(1e9 / RATE_HZ)


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("outage") / "o1"
    meta = simulate_and_record("o1", SPEC, VEHICLE, REC, out, dataset="kia")
    return out, meta


@pytest.fixture(scope="module")
def outage_ns(drive) -> tuple[int, int]:
    start = drive[1]["start_epoch_ns"]
    return start + int(START_S * 1e9), start + int((START_S + DURATION_S) * 1e9)


@pytest.fixture(scope="module")
def timeline(drive, tmp_path_factory) -> tuple[Path, dict]:
    work = tmp_path_factory.mktemp("outage_stages")
    decode_drive(drive[0], VEHICLE, work / "dec")
    root = work / "timeline"
    rep = timeline_drive(work / "dec", drive[0], VEHICLE, root / "drive=train_o1", rate_hz=RATE_HZ,
                         frame_tol_s=0.025, pose_stale_s=0.5, drive="train_o1")
    return root, rep


def test_the_staleness_limit_is_shorter_than_the_outage():
    assert max(c.stale_s for c in VEHICLE.channels.values()) < DURATION_S


def test_the_log_has_no_frame_inside_the_outage_and_frames_on_both_sides(drive, outage_ns):
    frames, _report = read_frames(drive[0] / "can.log")
    t = frames["t_ns"].to_numpy()
    start, end = outage_ns
    assert not np.any((t >= start) & (t < end))
    for bus in ("can0", "can1"):  # every bus falls silent, and every bus comes back
        tb = frames.filter(pl.col("bus") == bus)["t_ns"].to_numpy()
        assert np.any((tb < start) & (tb > start - 100_000_000)), bus
        assert np.any((tb >= end) & (tb < end + 100_000_000)), bus


def test_meta_records_the_outage_and_the_frames_it_lost(drive, outage_ns):
    out, meta = drive
    on_disk = yaml.safe_load((out / "meta.yaml").read_text())
    assert on_disk["spec"]["outages"] == [{"start_s": START_S, "duration_s": DURATION_S}]
    (rec,) = on_disk["can"]["outages"]
    assert (rec["start_s"], rec["duration_s"]) == (START_S, DURATION_S)
    assert (rec["start_ns"], rec["end_ns"]) == outage_ns
    # ~0.8 s of every message (OBD 100/50 Hz, OSCC 50 Hz, background traffic): hundreds of frames
    assert rec["frames_lost"] > 300
    can = on_disk["can"]
    assert can["frames_generated"] - can["frames_dropped"] - rec["frames_lost"] == can["lines_written"]
    assert on_disk == meta


def test_camera_and_gnss_keep_recording_through_the_outage(drive, outage_ns):
    start, end = outage_ns
    cam = pl.read_csv(drive[0] / "front.frames.csv")["t_ns"].to_numpy()
    gnss = pl.read_csv(drive[0] / "gnss.csv")["t_ns"].to_numpy()
    assert np.count_nonzero((cam >= start) & (cam < end)) >= 14  # 20 Hz
    assert np.count_nonzero((gnss >= start) & (gnss < end)) >= 7  # 10 Hz


def test_the_timeline_has_two_segments_split_where_the_outage_was(timeline, outage_ns):
    root, rep = timeline
    df = pl.read_parquet(root / "drive=train_o1" / "part.parquet")
    start, end = outage_ns
    assert rep["segments"] == 2 and sorted(df["segment"].unique().to_list()) == [0, 1]
    t, seg = df["t_ns"].to_numpy(), df["segment"].to_numpy()
    last0, first1 = t[seg == 0].max(), t[seg == 1].min()
    # the gap between the segments is the outage: nothing is held or interpolated across it
    assert start - 200_000_000 < last0 < start + 100_000_000  # a hold channel stays valid <= stale_s
    assert end <= first1 < end + 200_000_000
    assert not np.any((t >= start + 100_000_000) & (t < end))


def test_no_window_spans_the_gap(timeline, outage_ns, tmp_path):
    root, _ = timeline
    # the one drive as both a train and a test drive, so windows_dataset (the stage's function) runs
    shutil.copytree(root / "drive=train_o1", root / "drive=test_o1", dirs_exist_ok=True)
    windows_dataset(root, tmp_path, length=LENGTH, stride=STRIDE, test_drives=["test_*"],
                    inputs=["speed_mps", "steer_rad"], targets=["throttle", "brake", "torque"])
    start, end = outage_ns
    for split in ("train", "test"):
        w = pl.read_parquet(tmp_path / f"{split}.parquet", columns=["segment", "t0_ns"])
        t0, seg = w["t0_ns"].to_numpy(), w["segment"].to_numpy()
        t_last = t0 + (LENGTH - 1) * STEP_NS
        before, after = t_last < start, t0 >= end
        assert np.all(before | after), split  # no window holds a row inside the outage or crosses it
        assert np.all(seg[before] == 0) and np.all(seg[after] == 1)
        assert before.any() and after.any()  # windows on both sides of the gap


def test_a_drive_without_outages_records_none():
    spec = DriveSpec.from_dict("d", {"scenario": "train", "seed": 1, "duration_s": 10.0,
                                     "start_utc": "2021-03-04T05:06:07Z"})
    assert spec.outages == () and "outages" not in spec.meta()
    assert DriveSpec.from_dict("d", {"scenario": "train", "seed": 1, "duration_s": 10.0,
                                     "start_utc": "2021-03-04T05:06:07Z", "outages": []}).outages == ()


@pytest.mark.parametrize(("outages", "match"), [
    ([{"start_s": 1.0}], "missing keys"),
    ([{"start_s": 1.0, "duration_s": 0.5, "bus": "can0"}], "unknown keys"),
    ([{"start_s": 1.0, "duration_s": 0.0}], "duration_s must be > 0"),
    ([{"start_s": -1.0, "duration_s": 0.5}], "start_s must be >= 0"),
    ([{"start_s": 12.0, "duration_s": 0.5}], "after the drive"),
    ([{"start_s": 2.0, "duration_s": 1.0}, {"start_s": 2.5, "duration_s": 1.0}], "not overlapping"),
    ({"start_s": 2.0, "duration_s": 1.0}, "must be a list"),
])
def test_bad_outages_are_one_clear_error(outages, match):
    with pytest.raises(ValueError, match=match):
        DriveSpec.from_dict("d", {"scenario": "train", "seed": 1, "duration_s": 10.0,
                                  "start_utc": "2021-03-04T05:06:07Z", "outages": outages})


def test_udacity_drives_reject_outages(tmp_path):
    spec = DriveSpec(scenario="train", seed=1, duration_s=5.0, start_utc="2021-03-04T05:06:07Z",
                     outages=(CanOutage(1.0, 0.5),))
    with pytest.raises(ValueError, match="kia"):
        simulate_udacity("u", spec, {}, {}, tmp_path / "u")
