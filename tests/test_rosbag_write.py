"""Export -> Udacity ROS 1 bags (udacity.rosbag_write) -> export again: on a few seconds of simulated driving
(pipeline.sim.udacity_export), the bags split by time give back the same CSV values (float32 fields as
float32, the rest exactly), the same camera.csv rows and JPEG bytes, and the same timeline; raw rgb8 images,
resizing, the file order of out-of-order stamps, an absent optional stream, the CLI and each bad input.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import polars as pl
import pytest
from rosbags.rosbag1 import Reader

from pipeline.cli import main
from pipeline.udacity.export import UdacityFormatError, read_udacity_csv
from pipeline.udacity.format import UDACITY_COLUMNS
from pipeline.udacity.rosbag_read import drive_timeline, export_udacity_bags
from pipeline.udacity.rosbag_write import receive_times, write_udacity_bags

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 5.0
SPLIT_S = 2.0
FLOAT32 = {"steering.csv": ("angle", "torque", "speed"), "throttle.csv": ("throttle_input",),
           "brake.csv": ("brake_input",)}  # the dbw_mkz reports' float32 fields
STREAMS = ("steering.csv", "throttle.csv", "brake.csv", "gear.csv", "imu.csv", "gps.csv")


@pytest.fixture(scope="module")
def vehicle():
    from pipeline.vehicle.signal_map import load_vehicle

    return load_vehicle(REPO / "dbc" / "lincoln_mkz" / "vehicle.yaml")


@pytest.fixture(scope="module")
def export(tmp_path_factory, vehicle) -> Path:
    """A few seconds of simulated driving as a Udacity export (64 x 48 centre camera)."""
    from pipeline.sim.camera import CameraParams
    from pipeline.sim.road import generate_road
    from pipeline.sim.simulate import simulate_drive
    from pipeline.sim.udacity_export import write_udacity_drive
    from pipeline.sim.vehicle import VehicleParams

    sim = simulate_drive(generate_road("train", seed=7, length_m=200.0),
                         VehicleParams.from_dict(vehicle.constants), "normal", duration_s=DURATION_S, seed=3)
    out = tmp_path_factory.mktemp("udacity") / "drive_01"
    write_udacity_drive(sim, out, camera=CameraParams(width=64, height=48), seed=11)
    return out


@pytest.fixture(scope="module")
def bags(export, tmp_path_factory) -> tuple[Path, list[Path]]:
    d = tmp_path_factory.mktemp("bags") / "drive_01"
    return d, write_udacity_bags(export, d, split_s=SPLIT_S)


@pytest.fixture(scope="module")
def back(bags, tmp_path_factory) -> Path:
    """`n2c udacity export` of the bags."""
    out = tmp_path_factory.mktemp("back") / "drive_01"
    assert main(["udacity", "export", str(bags[0]), "--out", str(out), "--quiet"]) == 0
    return out


def _csv(path: Path) -> pl.DataFrame:
    return pl.read_csv(path, infer_schema_length=None)


def assert_same_values(a: Path, b: Path, files=STREAMS) -> None:
    """The stream CSVs of two exports hold the same values: float32 fields as float32, the rest exactly."""
    for f in files:
        x, y = _csv(a / f), _csv(b / f)
        assert x.columns == y.columns == list(UDACITY_COLUMNS[f]) and x.height == y.height > 0, f
        for c in x.columns:
            u, v = x[c].to_numpy(), y[c].to_numpy()
            if c in FLOAT32.get(f, ()):
                u, v = u.astype(np.float32), v.astype(np.float32)
            assert np.array_equal(u, v), (f, c)


# ------------------------------------------------------------------------------------------ round trip


def test_bags_are_split_by_time_and_named_in_time_order(bags, export):
    d, paths = bags
    assert len(paths) == int(DURATION_S // SPLIT_S) + 1 >= 2
    assert [p.name for p in paths] == sorted(p.name for p in d.iterdir()) == [
        f"drive_01_{k:03d}.bag" for k in range(len(paths))]
    spans, topics = [], set()
    for p in paths:
        with Reader(p) as r:
            spans.append((r.start_time, r.end_time))
            topics |= {(c.topic, c.msgtype) for c in r.connections}
            steer = next(c for c in r.connections if c.topic == "/vehicle/steering_report")
            assert "float32 steering_wheel_angle" in steer.msgdef.data  # the dbw_mkz definition travels
    t0, split = spans[0][0], int(SPLIT_S * 1e9)
    for k, (a, b) in enumerate(spans):  # rosbags' end_time: the last message's + 1 ns
        assert t0 + k * split <= a < b <= t0 + (k + 1) * split
    assert topics == {("/vehicle/steering_report", "dbw_mkz_msgs/msg/SteeringReport"),
                      ("/vehicle/throttle_report", "dbw_mkz_msgs/msg/ThrottleReport"),
                      ("/vehicle/brake_report", "dbw_mkz_msgs/msg/BrakeReport"),
                      ("/vehicle/gear_report", "dbw_mkz_msgs/msg/GearReport"),
                      ("/vehicle/imu/data_raw", "sensor_msgs/msg/Imu"),
                      ("/vehicle/gps/fix", "sensor_msgs/msg/NavSatFix"),
                      ("/center_camera/image_color/compressed", "sensor_msgs/msg/CompressedImage")}


def test_export_of_the_bags_gives_the_same_csv_values_and_images(export, back):
    assert_same_values(export, back)
    for f in STREAMS:  # stronger than asked: the text itself comes back
        assert (back / f).read_bytes() == (export / f).read_bytes(), f
    assert _csv(back / "camera.csv").equals(_csv(export / "camera.csv"))
    names = _csv(export / "camera.csv")["filename"].to_list()
    assert len(names) == DURATION_S * 20 and sorted(p.name for p in (back / "center").iterdir()) == sorted(
        Path(n).name for n in names)
    for n in names:
        assert (back / n).read_bytes() == (export / n).read_bytes(), n
    # interpolated.csv is recomputed from the same samples (float64 rounding may differ in the 12th digit)
    i, j = _csv(back / "interpolated.csv"), _csv(export / "interpolated.csv")
    assert i.drop("angle", "torque", "speed", "lat", "long", "alt").equals(
        j.drop("angle", "torque", "speed", "lat", "long", "alt"))
    for c in ("angle", "torque", "speed", "lat", "long", "alt"):
        np.testing.assert_allclose(i[c].to_numpy(), j[c].to_numpy(), rtol=1e-10, atol=1e-12)


def test_timeline_from_the_bag_folder_equals_that_from_the_export(export, bags, vehicle):
    kw = {"rate_hz": 20.0, "frame_tol_ns": 50_000_000}
    from_export, rep_e = drive_timeline(export, vehicle, **kw)
    from_bags, rep_b = drive_timeline(bags[0], vehicle, **kw)
    assert from_export.height > 50 and from_export["frame"].null_count() < from_export.height
    assert from_bags.equals(from_export)
    assert rep_b.to_dict()["segments"] == rep_e.to_dict()["segments"]


def test_raw_rgb8_images_and_resizing(export, tmp_path):
    d = tmp_path / "raw"
    write_udacity_bags(export, d, raw_images=True, image_size=(80, 60))
    assert [p.name for p in d.iterdir()] == ["drive_01.bag"]
    with Reader(d / "drive_01.bag") as r:
        cams = [c for c in r.connections if "camera" in c.topic]
        assert [(c.topic, c.msgtype) for c in cams] == [("/center_camera/image_color",
                                                         "sensor_msgs/msg/Image")]
    out = tmp_path / "exp"
    summary = export_udacity_bags([d], out)
    assert summary["images"] == {"center_camera": DURATION_S * 20} and summary["undecodable"] == 0
    cam, ref = _csv(out / "camera.csv"), _csv(export / "camera.csv")
    assert cam.drop("width", "height").equals(ref.drop("width", "height"))
    assert set(cam["width"]) == {80} and set(cam["height"]) == {60}
    n = ref["filename"][7]
    a = cv2.resize(cv2.imread(str(export / n)), (80, 60), interpolation=cv2.INTER_LINEAR)
    b = cv2.imread(str(out / n))
    assert b.shape == (60, 80, 3) and np.abs(a.astype(int) - b).mean() < 3  # rgb8 -> BGR, JPEG q95
    assert_same_values(export, out)


def test_jpeg_resize_reencodes(export, tmp_path):
    d = tmp_path / "small"
    write_udacity_bags(export, d, image_size=(32, 24), name="small")
    summary = export_udacity_bags([d / "small.bag"], tmp_path / "exp")
    cam = _csv(tmp_path / "exp" / "camera.csv")
    assert summary["undecodable"] == 0 and set(cam["width"]) == {32} and set(cam["height"]) == {24}


def test_out_of_order_stamps_keep_the_file_order(export, tmp_path):
    """Rows whose stamps go backwards (as bagdump writes them in receive order) come back in file order."""
    t = np.array([5, 3, 3, 9, 1, 10], np.int64)
    r = receive_times(t)
    assert np.all(np.diff(r) > 0) and np.all(r >= t) and r[0] == 5 and r[3] == 9
    src = tmp_path / "drive"
    src.mkdir()
    for p in export.iterdir():
        (src / p.name).symlink_to(p)
    lines = (export / "steering.csv").read_text().splitlines(keepends=True)
    lines[3], lines[4] = lines[4], lines[3]  # two rows swapped: stamps no longer increase
    (src / "steering.csv").unlink()
    (src / "steering.csv").write_text("".join(lines))
    (src / "throttle.csv").unlink()  # an optional stream left out: no topic, a header-only file back
    out = tmp_path / "exp"
    export_udacity_bags([write_udacity_bags(src, tmp_path / "b", split_s=1.0)[0].parent], out)
    assert (out / "steering.csv").read_text() == "".join(lines)
    assert (out / "throttle.csv").read_text() == "timestamp,throttle_input\n"
    assert_same_values(export, out, files=("brake.csv", "gear.csv", "imu.csv", "gps.csv"))


# ----------------------------------------------------------------------------------------------- CLI


def test_cli_bags(export, tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(["udacity", "bags", str(export), "--out", str(out), "--split-s", "2.5", "--quiet"])
    o, err = capsys.readouterr()
    assert (rc, err) == (0, "")
    assert o.startswith("2 bag(s), ") and "(JPEG images): drive_01_000.bag, drive_01_001.bag" in o
    assert o.endswith(f"-> {out}/\n")
    rc = main(["udacity", "bags", str(export), "--out", str(out), "--quiet"])
    _, err = capsys.readouterr()
    assert rc == 2 and err.startswith("n2c udacity: error: ") and "--overwrite" in err
    assert err.count("\n") == 1
    rc = main(["udacity", "bags", str(export), "--out", str(out), "--overwrite", "--raw", "--quiet"])
    o, _ = capsys.readouterr()
    assert rc == 0 and o.startswith("1 bag(s), ") and "raw rgb8" in o
    assert [p.name for p in out.iterdir()] == ["drive_01.bag"]


# ------------------------------------------------------------------------------------------ bad input


def _one_line_error(capsys, *argv: str) -> str:
    rc = main(["udacity", "bags", *argv, "--quiet"])
    out, err = capsys.readouterr()
    assert rc == 2 and out == "" and err.count("\n") == 1 and err.startswith("n2c udacity: error: "), err
    return err


def _copy(export: Path, dst: Path, drop: str | None = None) -> Path:
    dst.mkdir()
    for p in export.iterdir():
        if p.name != drop:
            (dst / p.name).symlink_to(p)
    return dst


def test_bad_input_is_one_line_and_leaves_the_output_alone(export, tmp_path, capsys):
    out = tmp_path / "o"
    err = _one_line_error(capsys, str(tmp_path / "nope"), "--out", str(out))
    assert "nope: no such folder" in err
    err = _one_line_error(capsys, str(_copy(export, tmp_path / "a", "steering.csv")), "--out", str(out))
    assert "missing steering.csv" in err
    err = _one_line_error(capsys, str(_copy(export, tmp_path / "b", "camera.csv")), "--out", str(out))
    assert "missing camera.csv" in err
    c = _copy(export, tmp_path / "c", "camera.csv")
    text = (export / "camera.csv").read_text().splitlines(keepends=True)
    (c / "camera.csv").write_text("".join(text[:3]) + "123,64,48,center_camera\n" + "".join(text[3:]))
    err = _one_line_error(capsys, str(c), "--out", str(out))
    assert "camera.csv:4: cannot parse '123,64,48,center_camera'" in err
    (c / "camera.csv").write_text("".join(text[:3]) + text[3].replace("center_camera", "rear_camera"))
    err = _one_line_error(capsys, str(c), "--out", str(out))
    assert "unknown frame_id 'rear_camera'" in err
    d = _copy(export, tmp_path / "d", "center")
    (d / "center").mkdir()
    err = _one_line_error(capsys, str(d), "--out", str(out))
    assert "camera.csv row 0: center/" in err and "no such file" in err
    err = _one_line_error(capsys, str(export), "--out", str(out), "--split-s", "0")
    assert "--split-s 0: must be a positive number" in err
    err = _one_line_error(capsys, str(export), "--out", str(out), "--size", "64")
    assert "--size '64': expected WIDTHxHEIGHT" in err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    with pytest.raises(UdacityFormatError, match="missing steering.csv"):
        write_udacity_bags(tmp_path / "a", out)
    with pytest.raises(ValueError, match="split_s must be a positive"):
        write_udacity_bags(export, out, split_s=-1.0)


def test_an_undecodable_jpeg_is_kept_as_recorded_but_refused_for_raw(export, tmp_path, capsys):
    e = _copy(export, tmp_path / "e", "center")
    (e / "center").mkdir()
    for p in (export / "center").iterdir():
        (e / "center" / p.name).symlink_to(p)
    first = read_udacity_csv(export / "camera.csv", {"filename": "str"})[0]["filename"][0]
    (e / first).unlink()
    (e / first).write_bytes(b"\xff\xd8" + bytes(100))
    write_udacity_bags(e, tmp_path / "ok")  # compressed: written as recorded, the reader counts it
    assert export_udacity_bags([tmp_path / "ok"], tmp_path / "x")["undecodable"] == 1
    err = _one_line_error(capsys, str(e), "--out", str(tmp_path / "o"), "--raw")
    assert f"{first}: cannot decode the JPEG (truncated)" in err
