"""End to end, a user's own vehicle and drives (README "Add a vehicle"): on a copy of the tiny build
(tests/e2e_repo.py) a user adds dbc/mycar/, a dataset and two drives with `n2c dataset add` /
`n2c drive add`, commits and runs `dvc repro`; a bad drive fails clearly and changes nothing."""

from __future__ import annotations

import json
import shutil

import polars as pl
import pytest
import yaml

from tests.e2e_repo import commit, copy_repo, git_state, run, tiny_repo, tree_digest


@pytest.fixture(scope="module")
def user_repo(tmp_path_factory) -> dict:
    """A copy of the built repo where a user adds a vehicle (dbc/mycar/), a dataset and two drives of their
    own with `n2c dataset add` / `n2c drive add`, commits, and runs `dvc repro`."""
    dst = copy_repo(tiny_repo(tmp_path_factory), tmp_path_factory.mktemp("user") / "n2c")
    shutil.copytree(dst / "dbc/kia_soul_ev", dst / "dbc/mycar")
    vmap = dst / "dbc/mycar/vehicle.yaml"
    vmap.write_text(vmap.read_text().replace("name: kia_soul_ev", "name: mycar", 1))
    drives = tmp_path_factory.mktemp("drives")
    (drives / "road_01").mkdir()
    for f in ("can.log", "front.mp4", "front.frames.csv", "gnss.csv"):  # a drive with a camera and GNSS
        shutil.copy2(dst / "data/sim/kia/train_01" / f, drives / "road_01" / f)
    shutil.copy2(dst / "data/sim/kia/test_01/can.log", drives / "evening.log")  # a bare log file
    commit(dst, "tiny repro")
    run(dst, "n2c", "dataset", "add", "mycar", "--vehicle", "dbc/mycar")
    run(dst, "n2c", "drive", "add", "mycar", str(drives / "road_01"))
    run(dst, "n2c", "drive", "add", "mycar", str(drives / "evening.log"), "--name", "test_01")
    commit(dst, "my car")
    before = tree_digest(dst / "data/raw")
    repro = run(dst, "dvc", "repro")
    return {"repo": dst, "before": before, "repro": repro, "drives": drives}


def test_user_dataset_and_drives_are_listed_and_tracked(user_repo):
    repo = user_repo["repo"]
    p = yaml.safe_load((repo / "params.yaml").read_text())
    assert p["datasets"]["mycar"]["drives"] == ["road_01", "test_01"]
    assert set(p["dvc_foreach"]["can_drives"]) >= {"mycar-road_01", "mycar-test_01"}
    for d in ("road_01", "test_01"):
        assert (repo / f"data/raw/mycar/{d}.dvc").exists()  # tracked with dvc add, committed to git
    assert "# one entry per dataset" in (repo / "params.yaml").read_text()  # the comments survive the edits
    src = user_repo["drives"]
    assert (repo / "data/raw/mycar/test_01/can.log").read_bytes() == (src / "evening.log").read_bytes()


def test_user_files_survive_repro_and_a_forced_simulate(user_repo):
    repo = user_repo["repo"]
    assert tree_digest(repo / "data/raw") == user_repo["before"]
    run(repo, "dvc", "repro", "--force", "--single-item", "simulate")
    assert tree_digest(repo / "data/raw") == user_repo["before"]


def test_user_dataset_stages_ran_and_queries_keep_datasets_apart(user_repo):
    repo = user_repo["repo"]
    out = user_repo["repro"].stdout
    for stage in ("decode@mycar-road_01", "timeline@mycar-test_01", "camera_frames@mycar-road_01",
                  "windows@mycar", "drive_plots@mycar"):
        assert f"Running stage '{stage}'" in out
    heights = {}
    for part in sorted((repo / "data/timeline").glob("*/drive=*/part.parquet")):
        heights[(part.parents[1].name,
                 part.parent.name.removeprefix("drive="))] = pl.read_parquet(part).height
    assert ("mycar", "test_01") in heights and ("kia", "test_01") in heights
    csv = run(repo, "n2c", "query", "--format", "csv",
               "SELECT dataset, drive, count(*) AS n FROM timeline GROUP BY ALL ORDER BY ALL").stdout
    got = {(r["dataset"], r["drive"]): r["n"] for r in pl.read_csv(csv.encode()).iter_rows(named=True)}
    assert got == heights
    summary = json.loads((repo / "reports/quality/summary.json").read_text())
    assert {"mycar/road_01", "mycar/test_01"} <= set(summary["drives"])
    assert (repo / "reports/drives/mycar/road_01.png").exists()
    assert (repo / "reports/drives/mycar/road_01_frame.png").exists()  # the user's camera made it through


def test_user_dataset_gets_its_results_table_and_series(user_repo):
    """The user's dataset is trained, evaluated and reported like the built-in ones: its own table of nets
    against every baseline in reports/README.md (the cells equal to the ones its evaluation holds) and a
    recorded-vs-predicted series plot of its test drive."""
    repo = user_repo["repo"]
    table = json.loads((repo / "reports/metrics/results_mycar.json").read_text())
    ev = json.loads((repo / "reports/evaluation/mycar.json").read_text())
    assert table["lstm5.huber.rmse.mean"] == ev["lstm5.huber.human.rmse.mean"]
    assert table["ridge_raw.human.rmse.mean"] == ev["ridge_raw.human.rmse.mean"]
    readme = (repo / "reports/README.md").read_text()
    assert "### mycar: every net against every baseline" in readme
    assert (repo / "reports/plots/figures/series_mycar_lstm5-huber_test_01.png").is_file()


def test_editing_a_map_outdates_exactly_the_stages_it_feeds(user_repo):
    repo = user_repo["repo"]
    vmap = repo / "dbc/mycar/vehicle.yaml"
    text = vmap.read_text()
    vmap.write_text(text + "# edited\n")
    try:
        status = json.loads(run(repo, "dvc", "status", "--json").stdout)
    finally:
        vmap.write_text(text)
    assert set(status) == {"decode@mycar-road_01", "decode@mycar-test_01", "timeline@mycar-road_01",
                           "timeline@mycar-test_01"}
    assert "changed" not in run(repo, "dvc", "status").stdout


def test_a_drive_without_its_log_fails_clearly_and_changes_nothing(user_repo, tmp_path):
    repo = user_repo["repo"]
    bad = tmp_path / "no_log"
    bad.mkdir()
    (bad / "gnss.csv").write_text("t_ns,x_m,y_m,heading_rad\n")
    state = git_state(repo)
    proc = run(repo, "n2c", "drive", "add", "mycar", str(bad), check=False)
    assert proc.returncode == 2 and "no can.log" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert git_state(repo) == state and not (repo / "data/raw/mycar/no_log").exists()
    # the same drive listed by hand (bypassing `drive add`): the stage says what is missing, nothing is lost
    shutil.copytree(bad, repo / "data/raw/mycar/no_log")
    p = (repo / "params.yaml").read_text()
    assert p.count("drives: [road_01, test_01]") == 1
    (repo / "params.yaml").write_text(p.replace("drives: [road_01, test_01]",
                                                "drives: [road_01, test_01, no_log]"))
    run(repo, "n2c", "dataset", "sync")
    commit(repo, "bad drive")
    state = git_state(repo)
    proc = run(repo, "dvc", "repro", check=False)
    assert proc.returncode != 0
    assert "data/raw/mycar/no_log/can.log: no CAN log in this drive" in proc.stdout + proc.stderr
    assert git_state(repo) == state
    assert tree_digest(repo / "data/raw/mycar/road_01") == {
        k.removeprefix("mycar/road_01/"): v
        for k, v in user_repo["before"].items() if k.startswith("mycar/road_01/")}
