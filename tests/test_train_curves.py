"""pipeline.learn.curves writes the bytes dvclive 3 writes for the same epochs (metrics.json and the
per-curve TSVs, a non-finite value included), and a new log replaces an old one's files."""

from __future__ import annotations

import math

import pytest

from pipeline.learn.curves import CurveLog

ROWS = [{"loss": 0.5, "val_loss": 0.25, "lr": 0.008},
        {"loss": 0.12345678901234567, "val_loss": math.nan, "lr": 0.0079},
        {"loss": 1e-7, "val_loss": 3.0, "lr": 0.0078}]


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_the_same_bytes_as_dvclive(tmp_path):
    dvclive = pytest.importorskip("dvclive")
    ours = CurveLog(tmp_path / "ours")
    for row in ROWS:
        ours.log(row)
    ours.end(best_val_loss=0.25, best_epoch=1, epochs_run=3)

    class Plain(dvclive.Live):  # as the stages used it: no DVC experiment, no dvc.yaml
        def _init_dvc(self) -> None:
            self._dvc_file = self._init_dvc_file()

    live = Plain(dir=str(tmp_path / "dvclive"), save_dvc_exp=False, dvcyaml=None, report=None, resume=False)
    for row in ROWS:
        for key in ("loss", "val_loss", "lr"):
            live.log_metric(key, row[key])
        live.next_step()
    live.summary.update({"best_val_loss": 0.25, "best_epoch": 1, "epochs_run": 3})
    live.end()
    theirs = _files(tmp_path / "dvclive")
    assert set(theirs) == {"metrics.json", "plots/metrics/loss.tsv", "plots/metrics/val_loss.tsv",
                           "plots/metrics/lr.tsv"}
    assert _files(tmp_path / "ours") == theirs


def test_a_new_log_replaces_the_old_curves(tmp_path):
    first = CurveLog(tmp_path)
    for row in ROWS:
        first.log(row)
    second = CurveLog(tmp_path)
    second.log(ROWS[0])
    assert (tmp_path / "plots/metrics/loss.tsv").read_text().splitlines() == ["step\tloss", "0\t0.5"]
    assert '"step": 0' in (tmp_path / "metrics.json").read_text()
