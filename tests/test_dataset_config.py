"""Datasets as params entries (project.dataset_config), `n2c dataset` / `n2c drive` (project.dataset_edit,
pipeline/cli/dataset.py), and the atomic directory swap the report stages rely on
(pipeline.core.atomic.replace_dir_atomic)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pipeline.cli import main
from pipeline.core.atomic import replace_dir_atomic
from pipeline.project.dataset_config import DatasetError, check_in_step, dataset_spec, derive_foreach

ROOT = Path(__file__).resolve().parents[1]


def _params(**datasets) -> dict:
    return {"datasets": datasets}


def test_the_committed_params_are_in_step():
    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    check_in_step(p)
    can = p["dvc_foreach"]["can_drives"]
    assert set(can) == {f"kia-{d}" for d in p["datasets"]["kia"]["drives"]}
    assert can["kia-test_01"] == {"dataset": "kia", "drive": "test_01", "vehicle": "dbc/kia_soul_ev",
                                  "raw": "data/sim/kia/test_01"}
    # the simulated datasets are exactly the drives the simulator makes
    for name in ("kia", "udacity"):
        assert set(p["datasets"][name]["drives"]) == set(p["simulate"][name])


def test_foreach_is_derived_per_kind_and_skips_datasets_without_drives():
    p = _params(a={"vehicle": "dbc/x", "drives": ["d1", "d2"]},
                u={"vehicle": "dbc/y", "source": "udacity", "raw": "data/sim/u", "drives": ["t"]},
                empty={"vehicle": "dbc/x"})
    f = derive_foreach(p)
    assert f["datasets"] == {"a": {"vehicle": "dbc/x", "raw": "data/raw/a"},
                             "u": {"vehicle": "dbc/y", "raw": "data/sim/u"}}
    assert list(f["can_drives"]) == ["a-d1", "a-d2"]
    assert f["can_drives"]["a-d2"]["raw"] == "data/raw/a/d2"
    assert f["udacity_drives"] == {
        "u-t": {"dataset": "u", "drive": "t", "vehicle": "dbc/y", "raw": "data/sim/u/t"}
    }


def test_out_of_step_foreach_is_refused_with_what_differs():
    p = _params(a={"vehicle": "dbc/x", "drives": ["d1"]})
    p["dvc_foreach"] = derive_foreach(p)
    check_in_step(p)
    p["datasets"]["a"]["drives"].append("d2")
    with pytest.raises(DatasetError, match=r"\+can_drives\.a-d2.*n2c dataset sync"):
        check_in_step(p)


@pytest.mark.parametrize("entry, msg", [
    ({"drives": ["a"]}, "no `vehicle`"),
    ({"vehicle": "dbc/x", "source": "candumb"}, "did you mean 'candump'"),
    ({"vehicle": "dbc/x", "drives": ["a/b"]}, "not a drive name"),
    ({"vehicle": "dbc/x", "drives": ["a", "a"]}, "listed twice"),
    ({"vehicle": "dbc/x", "drivers": ["a"]}, "did you mean 'drives'"),
])
def test_bad_dataset_entries_are_one_clear_line(entry, msg):
    with pytest.raises(DatasetError, match=msg):
        derive_foreach(_params(mine=entry))


def test_unknown_dataset_suggests_the_near_miss():
    p = _params(kia={"vehicle": "dbc/x", "drives": ["d"]}, udacity={"vehicle": "dbc/y", "drives": ["d"]})
    with pytest.raises(DatasetError, match="unknown dataset 'kai'; did you mean 'kia'"):
        dataset_spec(p, "kai")
    with pytest.raises(DatasetError, match=r"unknown dataset 'zzz' \(known: kia, udacity\)"):
        dataset_spec(p, "zzz")



def test_dataset_add_keeps_comments_and_syncs_foreach(project, capsys):
    before = (project / "params.yaml").read_text()
    assert main(["dataset", "add", "mine", "--vehicle", "dbc/kia_soul_ev", "--test-drives", "eval_*"]) == 0
    after = (project / "params.yaml").read_text()
    assert after.startswith(before.split("\ndvc_foreach:")[0].split("\nsimulate:")[0])  # untouched above
    p = yaml.safe_load(after)
    assert p["datasets"]["mine"] == {"vehicle": "dbc/kia_soul_ev", "source": "candump", "drives": [],
                                     "test_drives": ["eval_*"], "vision": False}
    check_in_step(p)
    assert "# simulator integration step (s)" in after
    assert main(["dataset", "add", "mine", "--vehicle", "dbc/kia_soul_ev"]) == 2
    assert "already exists" in capsys.readouterr().err


@pytest.mark.parametrize("args, msg", [
    (["--vehicle", "dbc/nope"], "not a vehicle folder"),
    (["--vehicle", "dbc/lincoln_mkz"], "does not fit dbc/lincoln_mkz"),
    (["--vehicle", "dbc/kia_soul_ev", "--source", "udacity"], "does not fit dbc/kia_soul_ev"),
])
def test_dataset_add_refuses_what_cannot_work(project, capsys, args, msg):
    before = (project / "params.yaml").read_bytes()
    assert main(["dataset", "add", "mine", *args]) == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1
    assert (project / "params.yaml").read_bytes() == before


def test_drive_add_copies_lists_and_refuses_bad_drives(project, capsys):
    assert main(["dataset", "add", "mine", "--vehicle", "dbc/kia_soul_ev"]) == 0
    src = project / "in"
    (src / "d1").mkdir(parents=True)
    (src / "d1" / "can.log").write_text("(1.000000) can0 123#00\n")
    (src / "log2.log").write_text("(2.000000) can0 123#01\n")
    (src / "nolog").mkdir()
    (src / "nolog" / "front.mp4").write_bytes(b"x")
    assert main(["drive", "add", "mine", str(src / "d1"), "--no-dvc"]) == 0
    assert main(["drive", "add", "mine", str(src / "log2.log"), "--name", "test_1", "--no-dvc"]) == 0
    assert (project / "data/raw/mine/d1/can.log").read_text() == "(1.000000) can0 123#00\n"
    assert (project / "data/raw/mine/test_1/can.log").read_text() == "(2.000000) can0 123#01\n"
    p = yaml.safe_load((project / "params.yaml").read_text())
    assert p["datasets"]["mine"]["drives"] == ["d1", "test_1"]
    check_in_step(p)
    capsys.readouterr()
    before = (project / "params.yaml").read_bytes()
    for args, msg in [([str(src / "nolog")], "no can.log"), ([str(src / "d1")], "already has a drive 'd1'"),
                      ([str(src / "gone")], "no such file"), (["x", "--name", "a"], "no such file")]:
        assert main(["drive", "add", "mine", *args, "--no-dvc"]) == 2
        assert msg in capsys.readouterr().err
    assert main(["drive", "add", "kia", str(src / "d1"), "--no-dvc"]) == 2
    assert "is the simulator's" in capsys.readouterr().err
    assert main(["drive", "add", "kai", str(src / "d1"), "--no-dvc"]) == 2
    assert "did you mean 'kia'" in capsys.readouterr().err
    assert (project / "params.yaml").read_bytes() == before
    assert sorted(p.name for p in (project / "data/raw/mine").iterdir()) == ["d1", "test_1"]


def test_a_udacity_drive_is_an_export_or_a_folder_of_bags(project, capsys):
    """Source udacity: a drive folder holds the export (steering.csv, ...) or the ROS bags (*.bag), which
    the udacity stages read alike (pipeline.udacity.rosbag_read.is_bag_drive)."""
    assert main(["dataset", "add", "ud", "--vehicle", "dbc/lincoln_mkz", "--source", "udacity"]) == 0
    from rosbags.rosbag1 import Writer

    src = project / "in"
    for d in ("exp_1", "bags_1", "empty"):
        (src / d).mkdir(parents=True)
    (src / "exp_1/steering.csv").write_text(
        "timestamp,angle,torque,speed\n1479425441182877835,0.01,0.2,3.5\n")
    with Writer(src / "bags_1/bags_1_000.bag"):  # an empty but valid ROS 1 bag (drive add reads its header)
        pass
    assert main(["drive", "add", "ud", str(src / "exp_1"), str(src / "bags_1"), "--no-dvc"]) == 0
    bag = (src / "bags_1/bags_1_000.bag").read_bytes()
    assert (project / "data/raw/ud/bags_1/bags_1_000.bag").read_bytes() == bag
    assert yaml.safe_load((project / "params.yaml").read_text())["datasets"]["ud"]["drives"] == [
        "exp_1", "bags_1"]
    capsys.readouterr()
    assert main(["drive", "add", "ud", str(src / "empty"), "--no-dvc"]) == 2
    err = capsys.readouterr().err
    assert "neither an udacity-driving-reader export (no steering.csv) nor a folder of ROS bags" in err
    assert len(err.strip().splitlines()) == 1


def test_replace_dir_atomic_keeps_the_old_directory_when_the_build_fails(tmp_path):
    out = tmp_path / "reports"
    out.mkdir()
    (out / "old.png").write_bytes(b"old")

    def broken(tmp: Path) -> None:
        (tmp / "half.png").write_bytes(b"half")
        raise RuntimeError("plot failed")

    with pytest.raises(RuntimeError):
        replace_dir_atomic(out, broken)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reports"]
    assert [p.name for p in out.iterdir()] == ["old.png"]
    assert replace_dir_atomic(out, lambda tmp: (tmp / "new.png").write_bytes(b"new")) == 3
    assert [p.name for p in out.iterdir()] == ["new.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reports"]
