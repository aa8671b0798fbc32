"""End to end: `dvc repro` on the tiny profile in a temporary copy of the repository (tests/e2e_repo.py),
then what it built: every dataset, model, prediction and table, a no-op second run, the same data from
`n2c fleet repro` on Ray, and every stage's declared sources.

A broken dvc.yaml, a stage that cannot find its inputs or a params key a stage does not know fails
here, before it can land. tests/test_e2e_user.py and tests/test_e2e_diff.py work on copies of the same
build.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import yaml

from tests.e2e_repo import copy_repo, files, run, sources_trace, tiny_repo


@pytest.fixture(scope="module")
def repo(tmp_path_factory) -> Path:
    return tiny_repo(tmp_path_factory)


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
    """The models half: every net x loss of the profile and the image nets per dataset, the baselines,
    one model file each (loadable without the training code), predictions for each model and test drive,
    the training curves as DVC plots, and predictions queryable by model."""
    from pipeline.models import load
    from pipeline.project.query import run_query
    from pipeline.timeline.runs import usable_runs

    p = yaml.safe_load((repo / "params.yaml").read_text())
    nets, losses = p["train"]["controller"]["nets"], p["train"]["controller"]["losses"]
    plain = p["train"]["controller"]["plain"]
    ablation = [f"{n}-{loss}-plain" for n in plain["nets"] for loss in plain["losses"]]
    rs = p["train"]["controller"]["reseed"]
    ablation += [f"{n}-{loss}-seed{s}" for n in rs["nets"] for loss in rs["losses"] for s in rs["seeds"]]
    for ds in ("kia", "udacity"):
        names = ([f"{n}-{loss}" for n in nets for loss in losses] + ablation
                 + list(p["train"]["vision"]["nets"]))
        for name in names:
            m = load(repo / "models" / ds / f"{name}.pt")
            assert m.meta["dataset"] == ds and "test_01" not in m.meta["train_drives"]
            assert (repo / f"reports/train/{ds}/{name}/metrics.json").is_file()
        names += ["zero", "mean", "ridge_raw", "ridge_physics", "image_zero", "image_mean"]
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
    n_models = len(nets) * len(losses) + len(ablation) + len(p["train"]["vision"]["nets"]) + 6
    assert got.height == 2 * n_models
    proc = run(repo, "dvc", "plots", "show", "--json", timeout=300)
    assert "reports/train/kia/lstm5-huber/plots/metrics/val_loss.tsv" in proc.stdout



def test_no_net_predicts_a_constant(repo):
    """The collapse guard: on every dataset's test drives, every controller net's predicted throttle
    varies at least half as much as the recorded throttle (a net stuck at a constant fails), measured here
    from the prediction files."""
    p = yaml.safe_load((repo / "params.yaml").read_text())
    c = p["train"]["controller"]
    names = [f"{n}-{loss}" for n in c["nets"] for loss in c["losses"]]
    ratio = {}
    for ds in ("kia", "udacity"):
        for name in names:
            pred = pl.concat([pl.read_parquet(f) for f in
                              sorted((repo / f"data/predictions/{ds}/{name}").glob("drive=*/part.parquet"))])
            y, yhat = pred["throttle"].to_numpy(), pred["throttle_pred"].to_numpy()
            ok = np.isfinite(y)
            ratio[ds, name] = float(np.std(yhat[ok]) / np.std(y[ok]))
    collapsed = {k for k, r in ratio.items() if r < 0.5}
    assert not collapsed, {k: ratio[k] for k in collapsed}


def test_every_net_reacts_to_input_noise(repo):
    """The noise study can tell a net that reads its inputs from one that ignores them: for every net of
    the noise table (and its retrains), its RMSE with noise of sigma = 1 on the inputs is at least 0.002
    above its RMSE without, recomputed here from the noise study's prediction files. (The plain-input
    ablation is not in the noise table: on the tiny drives it may ignore its inputs, which is its finding.)"""
    from pipeline.evaluate.metrics import error_metrics

    rmse = {}
    for d in sorted((repo / "data/evaluation").glob("*/noise/*/sigma*")):
        if d.name in ("sigma0", "sigma1") and not d.parent.name.endswith("-plain"):
            pred = pl.concat([pl.read_parquet(f) for f in sorted(d.glob("drive=*/part.parquet"))])
            m = error_metrics(pred, ["throttle", "brake", "torque"])
            rmse[d.parents[2].name, d.parent.name, d.name] = m["mean"]["rmse"]
    nets = {(ds, model) for ds, model, _ in rmse}
    assert len(nets) >= 4, nets
    small = {k: rmse[(*k, "sigma1")] - rmse[(*k, "sigma0")] for k in nets
             if not rmse[(*k, "sigma1")] - rmse[(*k, "sigma0")] >= 0.002}
    assert not small, small


def _leaves(d: dict, prefix: str = "") -> set[str]:
    out: set[str] = set()
    for k, v in d.items():
        out |= _leaves(v, f"{prefix}{k}.") if isinstance(v, dict) and v else {f"{prefix}{k}"}
    return out


def test_model_files_record_exactly_the_params_their_stage_declares(repo):
    """A training stage receives only the params dvc.yaml declares for it (so no undeclared key can change a
    model), and its model file records exactly those: every declared key is there, nothing else is."""
    from pipeline.models import load

    stages = yaml.safe_load((repo / "dvc.yaml").read_text())["stages"]
    p = yaml.safe_load((repo / "params.yaml").read_text())
    checked = 0
    stage_files = (("train", "*/*-*.pt"), ("train_plain", "*/*-*-plain.pt"), ("train_seed", "*/*-*-seed*.pt"),
                   ("train_image", "*/*.pt"))
    for stage, pattern in stage_files:
        for pt in sorted((repo / "models").glob(pattern)):
            net = pt.stem.split("-")[0]
            if stage == "train" and pt.stem.count("-") > 1:
                continue  # train_plain@'s (the ablation without the derived inputs) or train_seed@'s
            if stage == "train_image" and (net not in p["train"]["vision"]["nets"] or "-" in pt.stem):
                continue
            declared = {k.replace("${item.net}", net).replace("${item.dataset}", pt.parent.name)
                        for k in stages[stage]["params"]}
            declared = {k.removeprefix("train.") for k in declared if k.startswith("train.")}
            if stage == "train_seed":  # its seed is its matrix item (the file name), not train.seed
                assert "seed" not in declared
                assert load(pt).meta["params"]["seed"] == int(pt.stem.split("seed")[-1])
                declared.add("seed")
            got = _leaves(load(pt).meta["params"])
            assert all(any(g == d or g.startswith(d + ".") for d in declared) for g in got), \
                (pt, got - declared)
            assert all(any(g == d or g.startswith(d + ".") for g in got) or d.endswith(f".net.{net}")
                       for d in declared), (pt, declared - got)
            checked += 1
    assert checked >= 4


def test_one_cell_of_every_table_recomputes_from_the_prediction_files(repo):
    """reports/metrics/<table>.json is a copy of what the Parquet files give (pipeline.evaluate.metrics)."""
    import numpy as np

    from pipeline.evaluate.metrics import error_metrics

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
    proc = run(repo, "dvc", "status", timeout=120)
    assert "changed" not in proc.stdout, proc.stdout


def test_fleet_on_a_2_worker_ray_cluster_rebuilds_the_per_drive_data_byte_for_byte(repo, tmp_path):
    """engine: ray gives the data `dvc repro` gave: the per-drive outputs deleted in a copy of the repo,
    `n2c fleet repro --engine ray --workers 2` rebuilds them on a local Ray cluster, byte for byte, in the
    same hive layout, and DVC then finds the whole pipeline up to date."""
    pytest.importorskip("ray")
    copy = copy_repo(repo, tmp_path / "n2c")
    layers = ("data/decoded", "data/timeline", "data/frames")
    for sub in layers:
        shutil.rmtree(copy / sub)
    proc = run(copy, "n2c", "fleet", "repro", "--engine", "ray", "--workers", "2", "--drives-only",
               timeout=600)
    drives = yaml.safe_load((repo / "params.yaml").read_text())["dvc_foreach"]
    n = 3 * len(drives["can_drives"]) + 2 * len(drives["udacity_drives"])
    assert f"fleet: {n} succeeded, 0 failed" in proc.stderr
    for sub in layers:
        assert files(copy, sub) == files(repo, sub), sub
    status = run(copy, "dvc", "status", timeout=120)
    assert "changed" not in status.stdout, status.stdout


def test_every_stage_declares_the_source_it_ran(repo):
    """dvc.yaml lists, for every stage, each repo source file the stage's processes imported (their render
    workers included): a change to an undeclared module would otherwise leave stale outputs in place."""
    stages = yaml.safe_load((repo / "dvc.yaml").read_text())["stages"]
    by_script = {}
    for name, st in stages.items():
        body = st.get("do", st)
        by_script[Path(body["cmd"].split()[1]).stem] = (name, [d for d in body["deps"] if "${" not in d])
    ran = sources_trace(repo)
    assert set(ran) == set(by_script), "every stage script should have run and left its trace"
    undeclared, stale = {}, {}
    for script, imported in sorted(ran.items()):
        name, deps = by_script[script]
        missing = sorted(f for f in imported
                         if not any(f == d or f.startswith(d.rstrip("/") + "/") for d in deps))
        if missing:
            undeclared[name] = missing
        code = [d for d in deps if d.startswith(("pipeline/", "stages/"))]
        unused = sorted(d for d in code
                        if not any(f == d or f.startswith(d.rstrip("/") + "/") for f in imported))
        if unused:
            stale[name] = unused
    assert not undeclared, f"stages ran source files dvc.yaml does not list as their deps: {undeclared}"
    assert not stale, f"dvc.yaml lists source deps the stage never imports (stale; remove them): {stale}"
