"""`n2c drive add` reads the first bytes of each log as the stages will (pipeline.project.dataset_edit
_check_drive_source): a file n2c cannot read is refused in one line naming it, with exit 2, before
params.yaml, data/raw/ or a .dvc file is touched; a readable one is added as before. CAN logs go through
read.detect_format and the format's reader; udacity exports through the importer's own read of the
folder; ROS bags through their header record."""

from __future__ import annotations

import gzip
import random
from pathlib import Path

import can
import pytest
import yaml
from rosbags.rosbag1 import Writer

from pipeline.cli import main

GOOD_LOG = "".join(f"({1700000000 + i / 100:.6f}) can0 {0x100 + i % 3:03X}#{i % 256:02X}00112233445566\n"
                   for i in range(200))


def _random_bytes(path: Path, n: int = 64 * 1024) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(random.Random(20).randbytes(n))
    return path


def _refused(project: Path, capsys: pytest.CaptureFixture[str], dataset: str, src: Path, bad: Path,
             why: str) -> None:
    """`drive add` (with `dvc add`: nothing may get that far) exits 2 with one line naming `bad` and
    saying `why`, and nothing on disk changes."""
    before = (project / "params.yaml").read_bytes()
    capsys.readouterr()
    assert main(["drive", "add", dataset, str(src)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"n2c drive: error: {bad}: ") and why in err, err
    assert (project / "params.yaml").read_bytes() == before
    assert not (project / "data").exists()  # no copied folder, no .dvc file, no .gitignore


@pytest.fixture
def can_dataset(project: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    assert main(["dataset", "add", "mine", "--vehicle", "dbc/kia_soul_ev"]) == 0
    capsys.readouterr()
    return project


def test_random_bytes_named_can_log_are_refused_naming_the_file(can_dataset, capsys):
    bad = _random_bytes(can_dataset / "in/noise/can.log")
    _refused(can_dataset, capsys, "mine", bad.parent, bad,
             "unreadable CAN log: cannot tell the CAN log format (a .log file that is neither a candump -L "
             "log nor candump console output) (dataset mine has source candump)")
    bare = _random_bytes(can_dataset / "in/evening.log")  # a bare log file, copied in as can.log
    _refused(can_dataset, capsys, "mine", bare, bare, "unreadable CAN log")
    empty = can_dataset / "in/empty/can.log"
    empty.parent.mkdir()
    empty.write_bytes(b"")
    _refused(can_dataset, capsys, "mine", empty.parent, empty, "empty file")
    # candump console output without timestamps: the decode stage cannot time it either
    console = can_dataset / "in/console/can.log"
    console.parent.mkdir()
    console.write_text("  can0  100   [2]  11 22\n  can0  101   [1]  33\n")
    _refused(can_dataset, capsys, "mine", console.parent, console, "has no timestamps")


def test_a_known_extension_is_not_enough_the_content_is_read(project, capsys):
    """ASC, BLF, MF4, MCAP: the extension names the format, so detect_format does not look inside; the
    reader (or, for a big MF4, its signature) must accept the first bytes."""
    for source, name, why in (("asc", "can.asc", "not a Vector ASC log"),
                              ("blf", "can.blf", "not a BLF file"),
                              ("mf4", "can.mf4", "not an MF4 file"),
                              ("mcap", "can.mcap", "not an MCAP file")):
        assert main(["dataset", "add", f"d_{source}", "--vehicle", "dbc/kia_soul_ev",
                     "--source", source]) == 0
        bad = _random_bytes(project / f"in/{source}/{name}", 300 * 1024)  # bigger than what is read
        _refused(project, capsys, f"d_{source}", bad.parent, bad, why)


def test_good_logs_are_accepted_and_copied(can_dataset, capsys):
    src = can_dataset / "in"
    (src / "d1").mkdir(parents=True)
    (src / "d1/can.log").write_text(GOOD_LOG)
    (src / "d2").mkdir()
    (src / "d2/can.log").write_bytes(gzip.compress(GOOD_LOG.encode()))  # gzip content, as the readers take
    big = "".join(GOOD_LOG for _ in range(2000))  # 9 MB: only the first 256 KiB is read (cut mid-line)
    (src / "test_big.log").write_text(big)
    assert main(["drive", "add", "mine", str(src / "d1"), str(src / "d2"), "--no-dvc"]) == 0
    assert main(["drive", "add", "mine", str(src / "test_big.log"), "--no-dvc"]) == 0
    assert (can_dataset / "data/raw/mine/d1/can.log").read_text() == GOOD_LOG
    assert (can_dataset / "data/raw/mine/test_big/can.log").read_text() == big
    assert yaml.safe_load((can_dataset / "params.yaml").read_text())["datasets"]["mine"]["drives"] == [
        "d1", "d2", "test_big"]


def test_a_good_asc_log_is_accepted(project, capsys, tmp_path):
    assert main(["dataset", "add", "vec", "--vehicle", "dbc/kia_soul_ev", "--source", "asc"]) == 0
    (tmp_path / "r1").mkdir()
    writer = can.ASCWriter(str(tmp_path / "r1/can.asc"))
    for i in range(100):
        writer.on_message_received(can.Message(timestamp=1_700_000_000 + i / 100, arbitration_id=0x100,
                                               data=bytes(8), channel=0))
    writer.stop()
    assert main(["drive", "add", "vec", str(tmp_path / "r1"), "--no-dvc"]) == 0
    assert (project / "data/raw/vec/r1/can.asc").exists()


def test_udacity_exports_and_bags_must_be_readable(project, capsys):
    assert main(["dataset", "add", "ud", "--vehicle", "dbc/lincoln_mkz", "--source", "udacity"]) == 0
    src = project / "in"
    (src / "exp_1").mkdir(parents=True)
    (src / "exp_1/steering.csv").write_text("timestamp,angle,torque,speed\n" + "".join(
        f"{1_700_000_000_000_000_000 + i * 20_000_000},0.01,0.5,{i / 10}\n" for i in range(50)))
    (src / "bags_1").mkdir()
    with Writer(src / "bags_1/bags_1_000.bag"):
        pass  # an empty, closed (indexed) ROS 1 bag
    assert main(["drive", "add", "ud", str(src / "exp_1"), str(src / "bags_1"), "--no-dvc"]) == 0
    assert yaml.safe_load((project / "params.yaml").read_text())["datasets"]["ud"]["drives"] == [
        "exp_1", "bags_1"]
    noise = _random_bytes(src / "noise/steering.csv")
    _refused_keep_data(project, capsys, "ud", noise.parent, noise, "binary data, not a CSV")
    header = src / "header/steering.csv"
    header.parent.mkdir()
    header.write_text("time,angle\n1,2\n")
    _refused_keep_data(project, capsys, "ud", header.parent, header,
                       "header 'time,angle' lacks column(s) ['timestamp', 'speed', 'torque']")
    rows = src / "rows/steering.csv"
    rows.parent.mkdir()
    rows.write_text("timestamp,angle,torque,speed\nnot,a,number,row\n1.5,x,y,z\n")
    _refused_keep_data(project, capsys, "ud", rows.parent, rows, "none of its first 2 data rows parse")
    bag = _random_bytes(src / "bag_noise/x.bag")
    _refused_keep_data(project, capsys, "ud", bag.parent, bag, "not a ROS bag")
    data = (src / "bags_1/bags_1_000.bag").read_bytes()
    pos = data.find(b"index_pos=") + len(b"index_pos=")
    (src / "noidx").mkdir()
    (src / "noidx/n.bag").write_bytes(data[:pos] + bytes(8) + data[pos + 8:])  # a killed `rosbag record`'s
    _refused_keep_data(project, capsys, "ud", src / "noidx", src / "noidx/n.bag", "rosbag reindex")


def _refused_keep_data(project: Path, capsys: pytest.CaptureFixture[str], dataset: str, src: Path, bad: Path,
                       why: str) -> None:
    """As _refused, where earlier drives are already in data/raw/: that tree is left as it was."""
    before = sorted(p.relative_to(project) for p in (project / "data").rglob("*"))
    params = (project / "params.yaml").read_bytes()
    capsys.readouterr()
    assert main(["drive", "add", dataset, str(src), "--no-dvc"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"n2c drive: error: {bad}: ") and why in err, err
    assert (project / "params.yaml").read_bytes() == params
    assert sorted(p.relative_to(project) for p in (project / "data").rglob("*")) == before
