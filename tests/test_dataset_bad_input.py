"""Bad input on the dataset path: each case is a clear message or a counted skip, never a traceback."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.frames.read import read_frames
from pipeline.ingest.drive import decode_drive
from pipeline.sim.recorder import DriveSpec, RecordingParams, simulate_and_record
from pipeline.timeline.drive import timeline_drive
from pipeline.vehicle.signal_map import load_vehicle
from pipeline.video.codec import extract_frames

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = load_vehicle(ROOT / "dbc/kia_soul_ev/vehicle.yaml")
SPEC = DriveSpec(scenario="test", seed=9, duration_s=20.0, start_utc="2022-01-01T00:00:00Z", length_m=600.0)
REC = RecordingParams(camera={"width": 64, "height": 32}, drop_rate=0.0, corrupt_rate=0.0)


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bad") / "clean"
    simulate_and_record("clean", SPEC, VEHICLE, REC, out, dataset="kia")
    return out


def _copy(clean: Path, tmp_path: Path) -> Path:
    d = tmp_path / "drive"
    shutil.copytree(clean, d)
    return d


def _timeline(d: Path, tmp_path: Path) -> dict:
    decode_drive(d, VEHICLE, tmp_path / "dec")
    return timeline_drive(tmp_path / "dec", d, VEHICLE, tmp_path / "tl", rate_hz=50.0, frame_tol_s=0.025,
                          pose_stale_s=0.5, drive="drive")


def test_missing_required_channel_is_a_clear_error(clean, tmp_path):
    d = _copy(clean, tmp_path)
    log = d / "can.log"
    log.write_text("".join(x for x in log.read_text().splitlines(True) if " 4B0#" not in x))
    with pytest.raises(ValueError, match=r"wheel_speed_fl.*no frames.*n2c inspect"):
        _timeline(d, tmp_path)


def test_missing_channel_in_a_stage_prints_one_line(clean, tmp_path):
    # the stage scripts turn such errors into one line on stderr (N2C_DEBUG=1 shows the traceback)
    script = tmp_path / "stage.py"
    script.write_text(f"import sys; sys.path.insert(0, {str(ROOT / 'stages')!r})\nimport _params\n"
                      "raise ValueError('drive x: required channel(s) [\"brake\"] have no frames')\n")
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr and "error: drive x: required channel(s)" in proc.stderr


def test_truncated_log_counts_the_cut_line(clean, tmp_path):
    d = _copy(clean, tmp_path)
    data = (d / "can.log").read_bytes()
    lines = data.count(b"\n")
    (d / "can.log").write_bytes(data[: len(data) // 2 + 7])  # cut mid-line
    frames, rep = read_frames(d / "can.log")
    assert rep.bad <= 1 and len(frames) + rep.bad == data[: len(data) // 2 + 7].count(b"\n") + 1
    assert len(frames) < lines
    tl = _timeline(d, tmp_path)
    assert tl["rows"] > 0


def test_out_of_order_block_is_sorted_and_counted(clean, tmp_path):
    d = _copy(clean, tmp_path)
    rows = (d / "can.log").read_text().splitlines(True)
    a, b = len(rows) // 3, len(rows) // 3 + 500
    rows[a:b] = rows[a:b][::-1]  # a block written in reverse order (a logger's buffer flushed backwards)
    (d / "can.log").write_text("".join(rows))
    frames, rep = read_frames(d / "can.log")
    assert frames["t_ns"].is_sorted()
    assert any("order" in n for n in rep.notes), rep.notes
    clean_tl = _timeline(clean, tmp_path / "c")
    tl = _timeline(d, tmp_path)
    assert tl["rows"] == clean_tl["rows"] and tl["segments"] == clean_tl["segments"]


def test_corrupt_video_tail_is_reported_as_dropped_frames(clean, tmp_path):
    d = _copy(clean, tmp_path)
    video = d / "front.mp4"
    video.write_bytes(video.read_bytes()[: int(video.stat().st_size * 0.7)])
    _, report = extract_frames(video, d / "front.frames.csv", tmp_path / "frames", size=(32, 16))
    r = report.to_dict()
    n = len((d / "front.frames.csv").read_text().splitlines()) - 1
    assert r["frames_expected"] == n
    assert 0 < r["frames_decoded"] < n and r["dropped"] == n - r["frames_decoded"]
