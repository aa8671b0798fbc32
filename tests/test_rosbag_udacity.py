"""Udacity ROS 1 bags -> export layout, timeline and frames (udacity.rosbag_read), on bags written here
with `rosbags` and the dbw_mkz message definitions as the Udacity bags carry them (registered from .msg
text, so the reader must take them from the bag's connection records): values round-trip exactly
(float32), row counts and stamps, the export read back by the CSV importer, the timeline and frames from
the bags equal to those from their export, multi-bag merge order, and each bad-input case.

The dbw_mkz definitions and the message builders are pipeline.udacity.rosbag_write's (DBW_MSGS, typestore,
report_message, compressed_image): one copy for these tests, the bag writer and the bench.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import polars as pl
import pytest
from rosbags.rosbag1 import Writer

from pipeline.cli import main
from pipeline.udacity.bagdump import udacity_timeline
from pipeline.udacity.export import read_udacity_csv, udacity_frames
from pipeline.udacity.rosbag_read import (
    BagOptions,
    RosbagFormatError,
    drive_frames,
    drive_timeline,
    export_udacity_bags,
)
from pipeline.udacity.rosbag_write import DBW_MSGS, compressed_image, header, report_message, typestore
from pipeline.video.codec import open_frame_shards

REPO = Path(__file__).resolve().parents[1]
T0 = 1_479_424_215_000_000_000  # 2016-11-17, an HMB drive's epoch
W, H = 64, 48  # small frames keep the tests fast; the 640x480 throughput is measured in bench

TS = typestore()


def _header(t_ns: int, frame_id: str = ""):
    return header(t_ns, frame_id, ts=TS)


def jpeg_of(k: int) -> bytes:
    """A JPEG of uniform colour encoding frame k (BGR = k, 2k, 255 - k, mod 256)."""
    img = np.empty((H, W, 3), np.uint8)
    img[:] = (k % 256, (2 * k) % 256, (255 - k) % 256)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


def drive_values(seconds: float = 6.0, seed: int = 0) -> dict[str, list]:
    """(receive ns, header ns, message kind, payload) of a drive: steering/throttle/brake 50 Hz, imu 100 Hz,
    gear 20 Hz, gps 1 Hz, centre camera 20 Hz (+ left 10 Hz); header stamps 1-3 ms before receipt."""
    rng = np.random.default_rng(seed)
    ev: list[tuple[int, int, str, dict]] = []
    n_s = int(seconds * 50)

    def add(hz: float, kind: str, make, phase_ns: int) -> None:
        for i in range(int(seconds * hz)):
            th = T0 + phase_ns + int(i * 1e9 / hz)
            ev.append((th + int(rng.integers(1_000_000, 3_000_000)), th, kind, make(i)))

    angle = np.float32(rng.uniform(-3, 3, n_s))
    add(50, "steering", lambda i: {"steering_wheel_angle": float(angle[i]),
                                   "steering_wheel_torque": float(np.float32(0.0625 * (i % 17 - 8))),
                                   "speed": float(np.float32(5.0 + i * 0.01))}, 1_234_567)
    add(50, "throttle", lambda i: {"pedal_input": float(np.float32(0.15 + 0.001 * i))}, 3_000_001)
    add(50, "brake", lambda i: {"pedal_input": float(np.float32(0.15 + 0.0005 * i))}, 7_000_003)
    add(100, "imu", lambda i: {"ax": 0.01 * i, "ay": -0.02 * i, "az": 9.81}, 500_000)
    add(20, "gear", lambda i: {"state": 4, "cmd": 0}, 11_000_000)
    add(1, "gps", lambda i: {"lat": 37.3995 + 1e-5 * i, "lon": -122.108 + 2e-5 * i, "alt": 10.25,
                             "status": 0, "service": 1}, 40_000_000)
    add(20, "center", lambda i: {"k": i}, 13_000_000)
    add(10, "left", lambda i: {"k": 1000 + i}, 17_000_000)
    ev.sort(key=lambda e: e[0])
    return ev


TOPICS = {
    "steering": ("/vehicle/steering_report", "dbw_mkz_msgs/msg/SteeringReport"),
    "throttle": ("/vehicle/throttle_report", "dbw_mkz_msgs/msg/ThrottleReport"),
    "brake": ("/vehicle/brake_report", "dbw_mkz_msgs/msg/BrakeReport"),
    "imu": ("/vehicle/imu/data_raw", "sensor_msgs/msg/Imu"),
    "gear": ("/vehicle/gear_report", "dbw_mkz_msgs/msg/GearReport"),
    "gps": ("/vehicle/gps/fix", "sensor_msgs/msg/NavSatFix"),
    "center": ("/center_camera/image_color/compressed", "sensor_msgs/msg/CompressedImage"),
    "left": ("/left_camera/image_color/compressed", "sensor_msgs/msg/CompressedImage"),
}


def message(kind: str, th: int, v: dict, ts=TS, bad_jpeg: set[int] = frozenset()):
    """A report (udacity.rosbag_write's builders) or a camera image of uniform colour k (`jpeg_of`)."""
    if kind not in ("center", "left"):
        return report_message(kind, th, v, ts=ts)
    data = jpeg_of(v["k"])
    if v["k"] in bad_jpeg:
        data = data[:2] + bytes(len(data) - 2)  # SOI, then zeros: no scan, undecodable
    return compressed_image(th, f"{kind}_camera", data, ts=ts)


def write_bag(path: Path, events, *, kinds=None, ts=TS, bad_jpeg=frozenset(), chunk_bytes: int | None = None
              ) -> Path:
    with Writer(path) as w:
        if chunk_bytes:
            w.chunk_threshold = chunk_bytes
        conns = {}
        for t_recv, th, kind, v in events:
            if kinds is not None and kind not in kinds:
                continue
            if kind not in conns:
                conns[kind] = w.add_connection(TOPICS[kind][0], TOPICS[kind][1], typestore=ts)
            raw = ts.serialize_ros1(message(kind, th, v, ts, bad_jpeg), TOPICS[kind][1])
            w.write(conns[kind], t_recv, raw)
    return path


@pytest.fixture(scope="module")
def events():
    return drive_values()


@pytest.fixture(scope="module")
def one_bag(tmp_path_factory, events) -> Path:
    d = tmp_path_factory.mktemp("drive1")
    write_bag(d / "drive.bag", events)
    return d


@pytest.fixture(scope="module")
def export(one_bag, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("exp") / "export"
    return out, export_udacity_bags([one_bag], out, BagOptions(workers=2))


@pytest.fixture(scope="module")
def vehicle():
    from pipeline.vehicle.signal_map import load_vehicle

    return load_vehicle(REPO / "dbc" / "lincoln_mkz" / "vehicle.yaml")


def of(events, kind):
    return [(tr, th, v) for tr, th, k, v in events if k == kind]


# ---------------------------------------------------------------------------------------------- export


def test_export_values_round_trip_exactly(export, events):
    out, summary = export
    st = of(events, "steering")
    df, rep = read_udacity_csv(out / "steering.csv", {"timestamp": "int", "angle": "float", "torque": "float",
                                                      "speed": "float"}, bad_rows="error")
    assert df.height == len(st) == summary["rows"]["steering.csv"] and rep.bad_rows == 0
    assert df["timestamp"].to_list() == [th for _, th, _ in st]  # header stamps, in receive order
    for col, f in (("angle", "steering_wheel_angle"), ("torque", "steering_wheel_torque"),
                   ("speed", "speed")):
        got = df[col].to_numpy().astype(np.float32)
        assert np.array_equal(got, np.array([v[f] for _, _, v in st], np.float32)), col
    for kind, col in (("throttle", "throttle_input"), ("brake", "brake_input")):
        d, _ = read_udacity_csv(out / f"{kind}.csv", {"timestamp": "int", col: "float"}, bad_rows="error")
        assert np.array_equal(d[col].to_numpy().astype(np.float32),
                              np.array([v["pedal_input"] for _, _, v in of(events, kind)], np.float32))
    g, _ = read_udacity_csv(out / "gps.csv", {"timestamp": "int", "status": "int", "service": "int",
                                              "lat": "float", "long": "float", "alt": "float"},
                            bad_rows="error")
    gps = of(events, "gps")
    assert g["lat"].to_list() == pytest.approx([v["lat"] for *_, v in gps], abs=1e-11)
    assert g["status"].to_list() == [0] * len(gps) and g["service"].to_list() == [1] * len(gps)
    gear = (out / "gear.csv").read_text().splitlines()
    assert gear[0] == "timestamp,gear_state,gear_cmd" and gear[1].endswith(",4,0")
    imu, _ = read_udacity_csv(out / "imu.csv", {"timestamp": "int", "ax": "float"}, bad_rows="error")
    assert imu.height == len(of(events, "imu"))


def test_export_layout_is_bagdumps(export, events):
    out, summary = export
    from pipeline.udacity.format import UDACITY_COLUMNS

    for f, cols in UDACITY_COLUMNS.items():
        assert (out / f).read_text().split("\n", 1)[0] == ",".join(cols), f
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["center", "left", "right"]
    cam = pl.read_csv(out / "camera.csv")
    cams = [(th, k) for _, th, k, _ in events if k in ("center", "left")]
    assert cam.height == len(cams) == summary["rows"]["camera.csv"]
    assert cam["timestamp"].to_list() == [th for th, _ in cams]
    assert cam["frame_id"].to_list() == [f"{k}_camera" for _, k in cams]
    assert cam["filename"].to_list() == [f"{k}/{th}.jpg" for th, k in cams]
    assert set(cam["width"].to_list()) == {W} and set(cam["height"].to_list()) == {H}
    # the JPEG bytes are written as recorded
    first = of(events, "center")[0]
    assert (out / f"center/{first[1]}.jpg").read_bytes() == jpeg_of(first[2]["k"])
    interp = pl.read_csv(out / "interpolated.csv")
    assert interp.columns[0] == "index" and interp.height == cam.height


def test_the_csv_importer_reads_the_export_and_the_bags_alike(one_bag, export, vehicle):
    out, _ = export
    kw = {"rate_hz": 20.0, "frame_tol_ns": 50_000_000}
    from_csv, rep_csv = udacity_timeline(out, vehicle, **kw)
    from_bag, rep_bag = drive_timeline(one_bag, vehicle, **kw)
    assert from_csv.height > 50 and from_csv["frame"].null_count() < from_csv.height
    assert from_bag.equals(from_csv)
    assert rep_bag.to_dict()["segments"] == rep_csv.to_dict()["segments"]


def test_frames_from_the_bags_equal_those_from_the_export(one_bag, export, tmp_path):
    out, _ = export
    idx_b, rep_b = drive_frames(one_bag, tmp_path / "fb", size=(32, 24), shard_frames=40)
    idx_c, rep_c = udacity_frames(out, tmp_path / "fc", size=(32, 24), shard_frames=40)
    assert idx_b.table.equals(idx_c.table)
    fb, fc = open_frame_shards(tmp_path / "fb"), open_frame_shards(tmp_path / "fc")
    assert np.array_equal(fb.frames, fc.frames) and len(fb.frames) == rep_b["frames_decoded"] == 120
    assert np.array_equal(fb.get(fb.frames), fc.get(fc.frames))
    assert np.array_equal(fb.t_ns(fb.frames), fc.t_ns(fc.frames))
    keep = ("frames_decoded", "frames_expected", "dropped", "dropped_ranges", "out_of_order", "width",
            "height")
    assert {k: rep_b[k] for k in keep} == {k: rep_c[k] for k in keep}
    assert rep_b["fps"] == pytest.approx(rep_c["fps"]) == pytest.approx(20.0)


def test_receive_stamps_as_a_param(one_bag, tmp_path, events):
    out = tmp_path / "recv"
    export_udacity_bags([one_bag / "drive.bag"], out, BagOptions(stamp="receive", workers=1))
    t = pl.read_csv(out / "steering.csv")["timestamp"].to_list()
    assert t == [tr for tr, _, _ in of(events, "steering")]


# ------------------------------------------------------------------------------------------ multi-bag


def test_several_bags_of_a_drive_merge_in_time_order(tmp_path, events, export):
    """Split by time (two halves) and by topic (cameras apart): the same export as one bag."""
    half = events[len(events) // 2][0]
    d = tmp_path / "split"
    d.mkdir()
    dbw = {"steering", "gps", "gear", "imu"}
    write_bag(d / "b_second.bag", [e for e in events if e[0] >= half], kinds=dbw)
    write_bag(d / "a_first.bag", [e for e in events if e[0] < half], kinds=dbw)
    write_bag(d / "cameras.bag", events, kinds={"center", "left", "throttle", "brake"})
    out = tmp_path / "merged"
    summary = export_udacity_bags([d], out, BagOptions(workers=2))
    assert [Path(b).name for b in summary["bags"]] == ["a_first.bag", "b_second.bag", "cameras.bag"]
    ref, _ = export
    for f in ("steering.csv", "throttle.csv", "brake.csv", "gear.csv", "imu.csv", "gps.csv", "camera.csv",
              "interpolated.csv"):
        assert (out / f).read_bytes() == (ref / f).read_bytes(), f


# ------------------------------------------------------------------------------------------ CLI


def test_cli_export(one_bag, tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(["udacity", "export", str(one_bag), "--out", str(out), "--quiet"])
    o, err = capsys.readouterr()
    assert (rc, err) == (0, "")
    assert f"-> {out}/" in o and "steering.csv 300" in o
    rc = main(["udacity", "export", str(one_bag), "--out", str(out), "--quiet"])
    _, err = capsys.readouterr()
    assert rc == 2 and err.startswith("n2c udacity: error: ") and "--overwrite" in err
    assert err.count("\n") == 1


# ------------------------------------------------------------------------------------------ bad input


def _one_line_error(capsys, *argv) -> str:
    rc = main(["udacity", "export", *argv, "--quiet"])
    out, err = capsys.readouterr()
    assert rc == 2 and out == "" and err.count("\n") == 1 and err.startswith("n2c udacity: error: "), err
    return err


def test_a_bag_without_index_or_cut_short(tmp_path, one_bag, capsys):
    data = (one_bag / "drive.bag").read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "o"
    err = _one_line_error(capsys, str(cut), "--out", str(out))
    assert "cut.bag" in err and "cut short" in err
    # the record `rosbag record` leaves when killed: header index_pos 0 (patched in the bag header record)
    noidx = tmp_path / "noidx.bag"
    raw = bytearray(data)
    pos = raw.find(b"index_pos=") + len(b"index_pos=")
    raw[pos:pos + 8] = bytes(8)
    noidx.write_bytes(bytes(raw))
    err = _one_line_error(capsys, str(noidx), "--out", str(out))
    assert "no index" in err and "rosbag reindex" in err
    assert not out.exists() and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_a_missing_topic_lists_the_topics_present(tmp_path, events, capsys, vehicle):
    d = tmp_path / "nosteer"
    d.mkdir()
    write_bag(d / "x.bag", events[:400], kinds={"gps", "center"})
    err = _one_line_error(capsys, str(d), "--out", str(tmp_path / "o"))
    assert err.startswith("n2c udacity: error: x.bag: no topic /vehicle/steering_report (steering.csv); "
                          "the bag(s) hold: /center_camera/image_color/compressed")
    assert "/vehicle/gps/fix (sensor_msgs/msg/NavSatFix)" in err
    assert "/center_camera/image_color/compressed" in err
    with pytest.raises(RosbagFormatError, match="no topic /vehicle/steering_report .*hold: /center_camera"):
        drive_timeline(d, vehicle, rate_hz=20.0)
    assert not (tmp_path / "o").exists()


def test_a_definition_lacking_a_mapped_field(tmp_path, events, capsys):
    short = dict(DBW_MSGS)
    short["dbw_mkz_msgs/msg/SteeringReport"] = DBW_MSGS["dbw_mkz_msgs/msg/SteeringReport"].replace(
        "float32 steering_wheel_torque     # Nm\n", "")
    ts = typestore(short)
    d = tmp_path / "short"
    d.mkdir()
    ev = [e for e in events[:400] if e[2] in ("steering", "center")]
    with Writer(d / "x.bag") as w:
        conns = {}
        for tr, th, kind, v in ev:
            v = {k: x for k, x in v.items() if k != "steering_wheel_torque"}
            if kind not in conns:
                conns[kind] = w.add_connection(TOPICS[kind][0], TOPICS[kind][1], typestore=ts)
            w.write(conns[kind], tr, ts.serialize_ros1(message(kind, th, v, ts), TOPICS[kind][1]))
    err = _one_line_error(capsys, str(d), "--out", str(tmp_path / "o"))
    assert "/vehicle/steering_report" in err and "no field 'steering_wheel_torque'" in err
    assert "fields: header, steering_wheel_angle, steering_wheel_angle_cmd, speed" in err


def test_an_undecodable_image_is_skipped_and_counted(tmp_path, events, vehicle):
    from pipeline.quality import video_quality

    d = tmp_path / "badjpeg"
    d.mkdir()
    write_bag(d / "x.bag", events, bad_jpeg={3})
    idx, rep = drive_frames(d, tmp_path / "f", size=(32, 24))
    assert (rep["frames_expected"], rep["frames_decoded"], rep["dropped"]) == (120, 119, 1)
    cams = [(k, v["k"]) for _, _, k, v in events if k in ("center", "left")]
    frame3 = cams.index(("center", 3))  # its camera.csv row (left rows interleave)
    assert rep["dropped_frames"] == [{"frame": frame3, "file": rep["dropped_frames"][0]["file"],
                                      "reason": "truncated"}]  # SOI then zeros: no scan marker
    assert frame3 not in idx.table["frame"].to_list()
    q = video_quality(rep)
    assert (q["dropped"], q["dropped_ranges"], q["frames_decoded"]) == (1, [[frame3, frame3]], 119)
    assert q["notes"] == ["1 of 120 center_camera image(s) dropped (truncated)"]
    json.dumps(q)
    out = tmp_path / "exp"
    summary = export_udacity_bags([d], out)
    assert summary["undecodable"] == 1
    cam = pl.read_csv(out / "camera.csv")
    assert cam.height == 180 and (cam["width"] == 0).sum() == 1  # the row is kept: frame numbers stay
    # the export's own frames stage drops the same frame for the same reason
    _, rep_c = udacity_frames(out, tmp_path / "fc", size=(32, 24))
    assert rep_c["dropped_ranges"] == rep["dropped_ranges"]


def test_raw_image_color_is_converted(tmp_path):
    """sensor_msgs/Image rgb8 and bayer_rggb8 (the raw image_color topics) -> BGR frames."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    d = tmp_path / "raw"
    d.mkdir()
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = 200  # red in RGB
    steer = message("steering", T0, {"steering_wheel_angle": 0.5, "steering_wheel_torque": 0.0,
                                     "speed": 1.0})
    with Writer(d / "x.bag") as w:
        cs = w.add_connection("/vehicle/steering_report", "dbw_mkz_msgs/msg/SteeringReport", typestore=TS)
        c = w.add_connection("/center_camera/image_color", "sensor_msgs/msg/Image", typestore=ts)
        w.write(cs, T0, TS.serialize_ros1(steer, "dbw_mkz_msgs/msg/SteeringReport"))
        for k in range(3):
            img = ts.types["sensor_msgs/msg/Image"](
                header=_header(T0 + k * 50_000_000, "center_camera"), height=H, width=W, encoding="rgb8",
                is_bigendian=0, step=W * 3, data=rgb.reshape(-1))
            w.write(c, T0 + k * 50_000_000 + 1000, ts.serialize_ros1(img, "sensor_msgs/msg/Image"))
    _, rep = drive_frames(d, tmp_path / "f")
    fr = open_frame_shards(tmp_path / "f")
    assert rep["frames_decoded"] == 3 and tuple(fr.get([0])[0][0, 0]) == (0, 0, 200)
    summary = export_udacity_bags([d], tmp_path / "exp")
    assert summary["images"] == {"center_camera": 3}
    back = cv2.imread(str(next((tmp_path / "exp" / "center").glob("*.jpg"))))
    assert back.shape == (H, W, 3) and abs(int(back[0, 0, 2]) - 200) <= 3
    from pipeline.udacity.rosbag_read import decode_image

    bayer = ts.types["sensor_msgs/msg/Image"](header=_header(T0), height=4, width=4, encoding="bayer_rggb8",
                                              is_bigendian=0, step=4, data=np.full(16, 128, np.uint8))
    img, why = decode_image(bayer)
    assert why == "" and img.shape == (4, 4, 3)


def test_a_csv_drive_goes_through_the_csv_importer_unchanged(export, vehicle, tmp_path):
    out, _ = export
    a, _ = drive_timeline(out, vehicle, rate_hz=20.0)
    b, _ = udacity_timeline(out, vehicle, rate_hz=20.0)
    assert a.equals(b)


def test_the_cli_and_library_import_nothing_heavy():
    code = "import sys, pipeline.cli.udacity; print('rosbags' in sys.modules, 'numpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.stdout.split() == ["False", "False"], out.stderr


def test_params_yaml_udacity_bags_spells_out_the_code_defaults():
    """params.yaml shows every bag knob; what it says must be what the code does without it."""
    import yaml

    from pipeline.udacity.rosbag_read import DEFAULT_CAMERA_TOPICS, DEFAULT_TOPICS, BagOptions

    p = yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())["udacity_bags"]
    o = BagOptions.from_params(p)
    assert dict(o.topics) == DEFAULT_TOPICS and o.stamp == BagOptions().stamp == "header"
    assert {k: tuple(v) for k, v in o.camera_topics.items()} == DEFAULT_CAMERA_TOPICS
    assert set(p) == {"stamp", "topics", "camera_topics", "workers"}
