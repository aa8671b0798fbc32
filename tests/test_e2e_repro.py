"""End to end: `dvc repro` on the tiny profile in a temporary copy of the repository.

A broken dvc.yaml, a stage that cannot find its inputs or a params key a stage does not know fails
here, before it can land.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest
import yaml

from pipeline.profiles import apply_profile

ROOT = Path(__file__).resolve().parents[1]


def _repo_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                         capture_output=True, check=True).stdout.decode()
    return [f for f in out.split("\0") if f and (ROOT / f).is_file()]


@pytest.fixture(scope="module")
def repo(tmp_path_factory) -> Path:
    dst = tmp_path_factory.mktemp("e2e") / "n2c"
    for f in _repo_files():
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst / f)
    (dst / "dvc.lock").unlink(missing_ok=True)
    apply_profile(dst / "params.yaml", dst / "profiles/tiny.yaml")  # as `make repro PROFILE=tiny` does
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
           "N2C_TRACE_SOURCES": str(dst.parent / "sources")}  # stages/_params.py: the code each stage ran
    subprocess.run(["git", "init", "-q"], cwd=dst, check=True)
    proc = subprocess.run([str(Path(sys.executable).parent / "dvc"), "repro"], cwd=dst, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"dvc repro failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return dst


def test_repro_builds_every_dataset_artifact(repo):
    drives = yaml.safe_load((repo / "params.yaml").read_text())["datasets"]["kia"]["drives"]
    for d in drives:
        assert (repo / f"data/sim/kia/{d}/can.log").stat().st_size > 0
        assert any((repo / f"data/decoded/kia/drive={d}").glob("*.parquet"))
        assert (repo / f"data/timeline/kia/drive={d}/part.parquet").exists()
        assert any((repo / f"data/frames/kia/drive={d}").glob("frames-*.npy"))
    udacity = yaml.safe_load((repo / "params.yaml").read_text())["datasets"]["udacity"]["drives"]
    for d in udacity:
        assert (repo / f"data/sim/udacity/{d}/steering.csv").exists()
        assert (repo / f"data/timeline/udacity/drive={d}/part.parquet").exists()
        assert any((repo / f"data/frames/udacity/drive={d}").glob("frames-*.npy"))
    for ds in ("kia", "udacity"):
        w = repo / "data/windows" / ds
        train, test = pl.read_parquet(w / "train.parquet"), pl.read_parquet(w / "test.parquet")
        assert train.height > 0 and test.height > 0
        assert set(train["drive"]).isdisjoint(set(test["drive"]))
    summary = json.loads((repo / "reports/quality/summary.json").read_text())
    assert set(summary["drives"]) == {f"kia/{d}" for d in drives} | {f"udacity/{d}" for d in udacity}



def test_every_model_is_trained_and_predicts_every_test_row(repo):
    """The models half: 3 nets x 2 losses and the image nets per dataset, the baselines, one model file
    each (loadable without the training code), predictions for each model and test drive, the training
    curves as DVC plots, and predictions queryable by model."""
    from pipeline.models import load
    from pipeline.query import run_query
    from pipeline.windows import usable_runs

    p = yaml.safe_load((repo / "params.yaml").read_text())
    nets, losses = p["train"]["controller"]["nets"], p["train"]["controller"]["losses"]
    for ds in ("kia", "udacity"):
        names = [f"{n}-{loss}" for n in nets for loss in losses] + list(p["train"]["vision"]["nets"])
        for name in names:
            m = load(repo / "models" / ds / f"{name}.pt")
            assert m.meta["dataset"] == ds and "test_01" not in m.meta["train_drives"]
            assert (repo / f"reports/train/{ds}/{name}/metrics.json").is_file()
        names += ["zero", "mean", "image_zero", "image_mean"]
        tl = pl.read_parquet(repo / f"data/timeline/{ds}/drive=test_01/part.parquet")
        starts, lengths = usable_runs(tl, ["speed_mps", "steer_rad"])
        for name in names:
            pred = pl.read_parquet(repo / f"data/predictions/{ds}/{name}/drive=test_01/part.parquet")
            if name.startswith(("vision", "pilotnet", "image_")):
                assert pred.height == tl["frame"].is_not_null().sum() and "steer_rad_pred" in pred.columns
            else:
                assert pred.height == int(lengths.sum()), name  # every usable row predicted once
                assert pred["t_ns"].is_unique().all() and "throttle_pred" in pred.columns
    got = run_query("SELECT dataset, model, count(*) AS n FROM predictions GROUP BY ALL ORDER BY ALL",
                    root=repo / "data", dataset="predictions")
    assert got.height == 2 * (len(nets) * len(losses) + len(p["train"]["vision"]["nets"]) + 4)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.run([str(Path(sys.executable).parent / "dvc"), "plots", "show", "--json"], cwd=repo,
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "reports/train/kia/lstm5-huber/plots/metrics/val_loss.tsv" in proc.stdout



def test_one_cell_of_every_table_recomputes_from_the_prediction_files(repo):
    """reports/metrics/<table>.json is a copy of what the Parquet files give (pipeline.metrics)."""
    import numpy as np

    from pipeline.metrics import error_metrics

    ctl = ["throttle", "brake", "torque"]
    ev = repo / "data/evaluation"

    def pred(path: Path) -> pl.DataFrame:
        return pl.read_parquet(path / "drive=test_01" / "part.parquet")

    cells = {
        ("table1", "lstm5.human.rmse.mean"): error_metrics(pred(repo / "data/predictions/kia/lstm5-mse"),
                                                           ctl)["mean"]["rmse"],
        ("table2", "lstm5.pp_nn.mae.throttle"): error_metrics(pred(ev / "kia/pairs/lstm5-huber/pp_nn"),
                                                              ctl)["throttle"]["mae"],
        ("table2", "pid.mpc_pid.rmse.torque"): error_metrics(pred(ev / "kia/pairs/pid/mpc_pid"),
                                                             ctl)["torque"]["rmse"],
        ("table3", "conv.huber.rmse.mean"): error_metrics(pred(repo / "data/predictions/udacity/conv-huber"),
                                                          ctl)["mean"]["rmse"],
        ("noise", "kia.lstm5.huber.sigma1.rmse.mean"): error_metrics(
            pred(ev / "kia/noise/lstm5-huber/sigma1"), ctl)["mean"]["rmse"],
        ("table4", "udacity.vision.rmse.steer_rad"): error_metrics(
            pred(repo / "data/predictions/udacity/vision"), ["speed_mps", "steer_rad"])["steer_rad"]["rmse"],
        ("table6", "kia.vision.lstm5.huber.rmse.mean"): error_metrics(
            pred(ev / "kia/unified/vision+lstm5-huber"), ctl)["mean"]["rmse"],
    }
    run = pl.read_parquet(repo / "data/closed_loop/kia/test_01/pid.pp_pid.parquet")
    cells[("closed_loop", "kia.test_01.pid.pp_pid.cross_track_rms_m")] = float(
        np.sqrt(np.mean(run["cross_track_m"].to_numpy() ** 2)))
    for (table, key), want in cells.items():
        got = json.loads((repo / "reports/metrics" / f"{table}.json").read_text())[key]
        assert got == pytest.approx(want, rel=1e-9, abs=1e-12), (table, key)
    noise = json.loads((repo / "reports/metrics/noise.json").read_text())
    t1 = json.loads((repo / "reports/metrics/table2.json").read_text())
    assert noise["kia.lstm5.huber.sigma0.rmse.mean"] == pytest.approx(t1["lstm5.human.rmse.mean"], rel=1e-6)
    readme = (repo / "reports/README.md").read_text()
    assert "### Table I:" in readme and "### Closed loop" in readme and "figures/noise_rmse.png" in readme

def test_the_logging_outage_splits_the_drive_and_no_window_crosses_it(repo):
    tl = pl.read_parquet(repo / "data/timeline/kia/drive=train_02/part.parquet")
    assert tl["segment"].drop_nulls().n_unique() == 2
    w = pl.read_parquet(repo / "data/windows/kia/train.parquet").filter(pl.col("drive") == "train_02")
    assert set(w["segment"]) == set(tl["segment"].drop_nulls())
    ends = tl.group_by("segment").agg(pl.col("t_ns").max().alias("end"))
    length_ns = 50 * 20_000_000
    joined = w.join(ends, on="segment")
    assert (joined["t0_ns"] + length_ns - 20_000_000 <= joined["end"]).all()  # inside its own segment

def test_timeline_is_queryable_across_drives(repo):
    lf = pl.scan_parquet(str(repo / "data/timeline/kia/**/*.parquet"), hive_partitioning=True)
    per = lf.group_by("drive").agg(pl.len()).collect()
    assert per.height == 3


def test_repro_again_is_a_no_op(repo):
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.run([str(Path(sys.executable).parent / "dvc"), "status"], cwd=repo, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "changed" not in proc.stdout, proc.stdout


def _files(root: Path, sub: str) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted((root / sub).rglob("*")) if p.is_file()}


def test_fleet_on_a_2_worker_ray_cluster_rebuilds_the_per_drive_data_byte_for_byte(repo, tmp_path):
    """engine: ray gives the data `dvc repro` gave: the per-drive outputs deleted in a copy of the repo,
    `n2c fleet repro --engine ray --workers 2` rebuilds them on a local Ray cluster, byte for byte, in the
    same hive layout, and DVC then finds the whole pipeline up to date."""
    pytest.importorskip("ray")
    copy = tmp_path / "n2c"
    shutil.copytree(repo, copy, symlinks=True)
    layers = ("data/decoded", "data/timeline", "data/frames")
    for sub in layers:
        shutil.rmtree(copy / sub)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env.pop("N2C_TRACE_SOURCES", None)
    proc = subprocess.run([str(Path(sys.executable).parent / "n2c"), "fleet", "repro", "--engine", "ray",
                           "--workers", "2", "--drives-only"], cwd=copy, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    drives = yaml.safe_load((repo / "params.yaml").read_text())["dvc_foreach"]
    n = 3 * len(drives["can_drives"]) + 2 * len(drives["udacity_drives"])
    assert f"fleet: {n} succeeded, 0 failed" in proc.stderr
    for sub in layers:
        assert _files(copy, sub) == _files(repo, sub), sub
    status = subprocess.run([str(Path(sys.executable).parent / "dvc"), "status"], cwd=copy, env=env,
                            capture_output=True, text=True, timeout=120)
    assert status.returncode == 0 and "changed" not in status.stdout, status.stdout


def test_every_stage_declares_the_source_it_ran(repo):
    """dvc.yaml lists, for every stage, each repo source file the stage's processes imported (their render
    workers included): a change to an undeclared module would otherwise leave stale outputs in place."""
    stages = yaml.safe_load((repo / "dvc.yaml").read_text())["stages"]
    by_script = {}
    for name, st in stages.items():
        body = st.get("do", st)
        by_script[Path(body["cmd"].split()[1]).stem] = (name, [d for d in body["deps"] if "${" not in d])
    ran: dict[str, set[str]] = {}
    for f in (repo.parent / "sources").glob("*.json"):
        ran.setdefault(f.name.split(".")[0], set()).update(json.loads(f.read_text()))
    assert set(ran) == set(by_script), "every stage script should have run and left its trace"
    undeclared, stale = {}, {}
    for script, files in sorted(ran.items()):
        name, deps = by_script[script]
        missing = sorted(f for f in files
                         if not any(f == d or f.startswith(d.rstrip("/") + "/") for d in deps))
        if missing:
            undeclared[name] = missing
        code = [d for d in deps if d.startswith(("pipeline/", "stages/"))]
        unused = sorted(d for d in code
                        if not any(f == d or f.startswith(d.rstrip("/") + "/") for f in files))
        if unused:
            stale[name] = unused
    assert not undeclared, f"stages ran source files dvc.yaml does not list as their deps: {undeclared}"
    assert not stale, f"dvc.yaml lists source deps the stage never imports (stale; remove them): {stale}"


# ---- a user's own vehicle and drives (README "Add a vehicle") ----------------------------------------

def _run(repo: Path, *cmd: str, check: bool = True, timeout: int = 900) -> subprocess.CompletedProcess:
    bindir = Path(sys.executable).parent
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ['PATH']}"}
    env.pop("N2C_TRACE_SOURCES", None)
    exe = str(bindir / cmd[0]) if (bindir / cmd[0]).exists() else cmd[0]
    proc = subprocess.run([exe, *cmd[1:]], cwd=repo, env=env, capture_output=True, text=True, timeout=timeout)
    if check:
        assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def _tree_digest(root: Path) -> dict[str, str]:
    import hashlib

    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _git_state(repo: Path) -> tuple[str, dict[str, str]]:
    """`git status` plus the bytes of every git-tracked file: what a failed run must leave unchanged."""
    import hashlib

    status = _run(repo, "git", "status", "--porcelain").stdout
    files = _run(repo, "git", "ls-files", "-z").stdout.split("\0")
    return status, {f: hashlib.sha256((repo / f).read_bytes()).hexdigest()
                    for f in files if f and (repo / f).is_file()}


@pytest.fixture(scope="module")
def user_repo(repo, tmp_path_factory) -> dict:
    """A copy of the built repo where a user adds a vehicle (dbc/mycar/), a dataset and two drives of their
    own with `n2c dataset add` / `n2c drive add`, commits, and runs `dvc repro`."""
    dst = tmp_path_factory.mktemp("user") / "n2c"
    shutil.copytree(repo, dst, symlinks=True)
    shutil.copytree(dst / "dbc/kia_soul_ev", dst / "dbc/mycar")
    vmap = dst / "dbc/mycar/vehicle.yaml"
    vmap.write_text(vmap.read_text().replace("name: kia_soul_ev", "name: mycar", 1))
    drives = tmp_path_factory.mktemp("drives")
    (drives / "road_01").mkdir()
    for f in ("can.log", "front.mp4", "front.frames.csv", "gnss.csv"):  # a drive with a camera and GNSS
        shutil.copy2(dst / "data/sim/kia/train_01" / f, drives / "road_01" / f)
    shutil.copy2(dst / "data/sim/kia/test_01/can.log", drives / "evening.log")  # a bare log file
    _run(dst, "git", "add", "-A")
    _run(dst, "git", "-c", "user.email=e2e@n2c", "-c", "user.name=e2e", "commit", "-qm", "tiny repro")
    _run(dst, "n2c", "dataset", "add", "mycar", "--vehicle", "dbc/mycar")
    _run(dst, "n2c", "drive", "add", "mycar", str(drives / "road_01"))
    _run(dst, "n2c", "drive", "add", "mycar", str(drives / "evening.log"), "--name", "test_01")
    _run(dst, "git", "add", "-A")
    _run(dst, "git", "-c", "user.email=e2e@n2c", "-c", "user.name=e2e", "commit", "-qm", "my car")
    before = _tree_digest(dst / "data/raw")
    repro = _run(dst, "dvc", "repro")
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
    assert _tree_digest(repo / "data/raw") == user_repo["before"]
    _run(repo, "dvc", "repro", "--force", "--single-item", "simulate")
    assert _tree_digest(repo / "data/raw") == user_repo["before"]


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
    csv = _run(repo, "n2c", "query", "--format", "csv",
               "SELECT dataset, drive, count(*) AS n FROM timeline GROUP BY ALL ORDER BY ALL").stdout
    got = {(r["dataset"], r["drive"]): r["n"] for r in pl.read_csv(csv.encode()).iter_rows(named=True)}
    assert got == heights
    summary = json.loads((repo / "reports/quality/summary.json").read_text())
    assert {"mycar/road_01", "mycar/test_01"} <= set(summary["drives"])
    assert (repo / "reports/drives/mycar/road_01.png").exists()
    assert (repo / "reports/drives/mycar/road_01_frame.png").exists()  # the user's camera made it through


def test_editing_a_map_outdates_exactly_the_stages_it_feeds(user_repo):
    repo = user_repo["repo"]
    vmap = repo / "dbc/mycar/vehicle.yaml"
    text = vmap.read_text()
    vmap.write_text(text + "# edited\n")
    try:
        status = json.loads(_run(repo, "dvc", "status", "--json").stdout)
    finally:
        vmap.write_text(text)
    assert set(status) == {"decode@mycar-road_01", "decode@mycar-test_01", "timeline@mycar-road_01",
                           "timeline@mycar-test_01"}
    assert "changed" not in _run(repo, "dvc", "status").stdout


def test_a_drive_without_its_log_fails_clearly_and_changes_nothing(user_repo, tmp_path):
    repo = user_repo["repo"]
    bad = tmp_path / "no_log"
    bad.mkdir()
    (bad / "gnss.csv").write_text("t_ns,x_m,y_m,heading_rad\n")
    state = _git_state(repo)
    proc = _run(repo, "n2c", "drive", "add", "mycar", str(bad), check=False)
    assert proc.returncode == 2 and "no can.log" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert _git_state(repo) == state and not (repo / "data/raw/mycar/no_log").exists()
    # the same drive listed by hand (bypassing `drive add`): the stage says what is missing, nothing is lost
    shutil.copytree(bad, repo / "data/raw/mycar/no_log")
    p = (repo / "params.yaml").read_text()
    assert p.count("drives: [road_01, test_01]") == 1
    (repo / "params.yaml").write_text(p.replace("drives: [road_01, test_01]",
                                                "drives: [road_01, test_01, no_log]"))
    _run(repo, "n2c", "dataset", "sync")
    _run(repo, "git", "add", "-A")
    _run(repo, "git", "-c", "user.email=e2e@n2c", "-c", "user.name=e2e", "commit", "-qm", "bad drive")
    state = _git_state(repo)
    proc = _run(repo, "dvc", "repro", check=False)
    assert proc.returncode != 0
    assert "data/raw/mycar/no_log/can.log: no CAN log in this drive" in proc.stdout + proc.stderr
    assert _git_state(repo) == state
    assert _tree_digest(repo / "data/raw/mycar/road_01") == {
        k.removeprefix("mycar/road_01/"): v
        for k, v in user_repo["before"].items() if k.startswith("mycar/road_01/")}



def test_a_changed_training_param_shows_in_metrics_diff_and_report_diff(repo):
    """Commit, change a training knob of one net, rerun, commit: `dvc metrics diff` and `n2c report diff`
    both show the cells that moved and only those (on the tiny repo, last: it changes it)."""
    ident = ("-c", "user.email=e2e@n2c", "-c", "user.name=e2e")
    _run(repo, "git", "add", "-A")
    _run(repo, "git", *ident, "commit", "-qm", "tiny repro")
    params = repo / "params.yaml"
    text = params.read_text()
    old = "      conv: {}                      # 5 causal convolutions"
    assert old in text
    params.write_text(text.replace(old, "      conv: {kernel_size: 2}        # 5 causal convolutions"))
    status = json.loads(_run(repo, "dvc", "status", "--json").stdout)
    assert {s for s in status if s.startswith("train")} == {  # this net's trainings, no other
        "train@kia-conv-mse", "train@kia-conv-huber", "train@udacity-conv-mse", "train@udacity-conv-huber"}
    _run(repo, "dvc", "repro")
    _run(repo, "git", "add", "-A")
    _run(repo, "git", *ident, "commit", "-qm", "conv kernel 2")
    dvc_diff = _run(repo, "dvc", "metrics", "diff", "HEAD~1", "HEAD").stdout
    assert "reports/metrics/table1.json" in dvc_diff and "conv.human.rmse.mean" in dvc_diff
    assert "lstm5.human.rmse.mean" not in dvc_diff  # the other nets' cells did not move
    ours = _run(repo, "n2c", "report", "diff", "HEAD~1", "HEAD", "--table", "table1").stdout
    assert "table1:" in ours and "conv.human.rmse.mean" in ours and "lstm5.human" not in ours
    md = _run(repo, "n2c", "report", "diff", "HEAD~1", "HEAD", "--format", "markdown").stdout
    assert "| `conv.human.rmse.mean` |" in md
