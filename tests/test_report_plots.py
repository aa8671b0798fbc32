"""The report's training-curve figure reads dvclive's per-epoch TSVs as dvclive writes them."""

from __future__ import annotations

import numpy as np

from pipeline.report.figures import _read_tsv_curve, training_curves


def _curve(d, name, values):
    d.mkdir(parents=True, exist_ok=True)
    rows = "".join(f"{i}\t{v!r}\n" for i, v in enumerate(values))
    (d / f"{name}.tsv").write_text(f"step\t{name}\n{rows}", encoding="utf-8")


def test_tsv_curve_round_trips_steps_and_values(tmp_path):
    vals = [0.0042118790189493195, 0.0011569707834089523, 7.5e-4]
    _curve(tmp_path, "val_loss", vals)
    step, value = _read_tsv_curve(tmp_path / "val_loss.tsv")
    assert step.tolist() == [0, 1, 2] and np.array_equal(value, vals)
    _curve(tmp_path, "one", [0.5])  # a single epoch is still one row, not a scalar
    assert _read_tsv_curve(tmp_path / "one.tsv")[1].tolist() == [0.5]


def test_training_curves_one_png_per_dataset_none_without_curves(tmp_path):
    train = tmp_path / "train"
    assert training_curves(train, tmp_path / "a.png", "x") is None          # no folder
    (train / "lstm5-mse").mkdir(parents=True)                               # a model without curves
    assert training_curves(train, tmp_path / "a.png", "x") is None
    for model in ("lstm5-mse", "vision"):
        _curve(train / model / "plots/metrics", "loss", [0.3, 0.2, 0.1])
        _curve(train / model / "plots/metrics", "val_loss", [0.4, 0.3, 0.25])
    out = training_curves(train, tmp_path / "fig" / "training.png", "kia")
    assert out == tmp_path / "fig" / "training.png"
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
