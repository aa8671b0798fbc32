"""`n2c models list|show` through main(): the table is read from the model files and the predictions."""

from __future__ import annotations

import json

import polars as pl
import pytest

from pipeline import models
from pipeline.cli import main

META = {"dataset": "d", "kind": "controller", "inputs": ["speed_mps", "steer_rad"],
        "targets": ["throttle", "brake", "torque"], "n_parameters": 0, "history": [{"val_loss": 0.5}],
        "best_val_loss": 0.5, "best_epoch": 1, "train_time_s": 1.5, "train_windows": 10}


@pytest.fixture
def tree(tmp_path):
    cfg = {"n_out": 3, "value": [0.1, 0.0, 0.0], "kind": "sequence"}
    models.save(tmp_path / "models/d/mean.pt", models.build("mean", **cfg), name="mean", config=cfg,
                meta=META)
    pred = tmp_path / "pred/d/mean/drive=t/part.parquet"
    pred.parent.mkdir(parents=True)
    pl.DataFrame({"throttle": [0.1, 0.3], "throttle_pred": [0.1, 0.1], "brake": [0.0, 0.0],
                  "brake_pred": [0.0, 0.0], "torque": [0.0, 0.0],
                  "torque_pred": [0.0, 0.0]}).write_parquet(pred)
    return tmp_path


def test_models_list_reads_meta_and_recomputes_test_rmse(tree, capsys):
    assert main(["models", "list", "--root", str(tree / "models"), "--predictions", str(tree / "pred"),
                 "--format", "json"]) == 0
    row = json.loads(capsys.readouterr().out.splitlines()[0])
    assert row["model"] == "mean" and row["val_loss"] == 0.5 and row["epochs"] == 1
    assert row["test_rmse"] == pytest.approx((0.2 / 2 ** 0.5) / 3)  # throttle rmse 0.1414, others 0


def test_train_time_comes_from_the_timing_log(tree, capsys):
    (tree / "logs/d").mkdir(parents=True)
    (tree / "logs/d/mean.json").write_text(json.dumps({"train_time_s": 42.5}))
    models.save(tree / "models/d/lstm.pt", models.build("mean", n_out=3, value=[0, 0, 0], kind="sequence"),
                name="mean", config={"n_out": 3, "value": [0, 0, 0], "kind": "sequence"},
                meta={k: v for k, v in META.items() if k != "train_time_s"})
    assert main(["models", "list", "--root", str(tree / "models"), "--logs", str(tree / "logs"),
                 "--format", "json"]) == 0
    rows = {r["model"]: r for r in map(json.loads, capsys.readouterr().out.splitlines())}
    assert rows["mean"]["train_time_s"] == 42.5          # the log wins over an old file's meta (1.5)
    assert rows["lstm"]["train_time_s"] is None          # no log, no meta: unknown, not 0


def test_models_list_markdown_and_errors(tree, capsys):
    assert main(["models", "list", "--root", str(tree / "models"), "--format", "markdown"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("| dataset | model |") and "| d | mean |" in out
    assert main(["models", "list", "--root", str(tree / "nothing")]) == 2
    assert "no model files" in capsys.readouterr().err
    assert main(["models", "show", str(tree / "models/d/mean.pt")]) == 0
    assert json.loads(capsys.readouterr().out)["net"] == "mean"
    (tree / "bad.pt").write_bytes(b"not a model")
    assert main(["models", "show", str(tree / "bad.pt")]) == 2
    assert "bad.pt" in capsys.readouterr().err
