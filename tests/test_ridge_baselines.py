"""The linear baselines and the causal feature layer, against truth computed here with numpy: the ridge
baselines' predictions equal a least-squares fit done in the test on features built by hand, the physics
ridge sees the causal acceleration, the feature layer's differences are edge-padded causal ones, and the
correlated augmentation noise leaves the per-step change of the inputs nearly intact."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
import torch

from pipeline.dataset.sequence_batches import smooth_noise
from pipeline.models import build, load
from pipeline.models.features import CausalFeatures, derivative_scale
from pipeline.models.ridge import fit_ridge

RATE = 50.0


def _drive(seed: int, n: int) -> pl.DataFrame:
    """A drive whose throttle follows the acceleration (a pedal controller does), brake its negative."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    speed = 8 + 3 * np.sin(2 * np.pi * t / 7 + seed) + 1.5 * np.sin(2 * np.pi * t / 2.3 + 2 * seed)
    speed = speed + rng.normal(0, 0.01, n)
    accel = np.gradient(speed, 1 / RATE)
    steer = 0.3 * np.sin(2 * np.pi * t / 5 + 2 * seed)
    return pl.DataFrame({"t_ns": (1_600_000_000 * 10**9 + (t * 1e9).round()).astype(np.int64),
                         "segment": np.zeros(n, np.int32), "speed_mps": speed, "steer_rad": steer,
                         "throttle": np.clip(0.2 + 0.05 * accel, 0, 1), "brake": np.clip(-0.05 * accel, 0, 1),
                         "torque": np.clip(1.5 * steer, -1, 1)})


@pytest.fixture(scope="module")
def windows_dir(tmp_path_factory):
    from pipeline.dataset.norm import fit_norm
    from pipeline.dataset.windows import build_windows, write_windows

    out = tmp_path_factory.mktemp("windows")
    tl = {d: _drive(i + 1, n) for i, (d, n) in enumerate((("a", 4500), ("b", 3000), ("c", 1500)))}
    w = build_windows(tl, length=50, stride=10)
    train, test = w.filter(pl.col("drive") != "c"), w.filter(pl.col("drive") == "c")
    write_windows(train, test, fit_norm(train), out, meta={"length": 50, "stride": 10, "rate_hz": RATE})
    return out


def test_feature_layer_appends_edge_padded_causal_differences():
    x = np.random.default_rng(0).normal(size=(2, 30, 2)).astype(np.float32)
    layer = CausalFeatures(2, lags=[1, 4], scale=[1.0, 2.0, 3.0, 4.0])
    got, _ = layer(torch.from_numpy(x))
    pad = np.concatenate([np.repeat(x[:, :1], 4, axis=1), x], axis=1)  # the first sample repeated
    d1 = x - pad[:, 3:33]
    d4 = x - pad[:, 0:30]
    want = np.concatenate([x, d1 * [1.0, 2.0], d4 * [3.0, 4.0]], axis=2)
    np.testing.assert_allclose(got.numpy(), want, atol=1e-6)
    assert np.all(got.numpy()[:, 0, 2:] == 0)  # a run's first step has no rate of change
    # streamed in pieces with the carried state: the same features
    a, s = layer(torch.from_numpy(x[:, :7]))
    b, _ = layer(torch.from_numpy(x[:, 7:]), s)
    np.testing.assert_allclose(torch.cat([a, b], 1).numpy(), want, atol=1e-6)
    scale = derivative_scale(x, [1, 4])
    np.testing.assert_allclose(scale[:2], 1 / (x[:, 1:] - x[:, :-1]).reshape(-1, 2).std(axis=0), rtol=1e-5)


def _numpy_ridge(F: np.ndarray, Y: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Ridge on standardised features, solved here as an augmented least-squares problem."""
    mu, sd = F.mean(0), F.std(0)
    Z = (F - mu) / sd
    A = np.vstack([Z, np.sqrt(alpha) * np.eye(Z.shape[1])])
    B = np.vstack([Y - Y.mean(0), np.zeros((Z.shape[1], Y.shape[1]))])
    Ws = np.linalg.lstsq(A, B, rcond=None)[0].T
    W = Ws / sd
    return W, Y.mean(0) - W @ mu


def test_ridge_baselines_match_a_numpy_fit_and_the_physics_one_sees_acceleration(windows_dir, tmp_path):
    from pipeline.dataset.norm import load_norm_json, mean_std
    from pipeline.dataset.windows import WindowDataset
    from pipeline.evaluate.predict import predict_controller
    from pipeline.learn.jobs import make_baselines

    written = make_baselines(windows_dir, tmp_path, dataset="t",
                             validation={"block_s": 10.0, "val_every": 5, "gap_windows": 1})
    assert {p.stem for p in written} == {"zero", "mean", "ridge_raw", "ridge_physics"}
    ds, norm = WindowDataset(windows_dir / "train.parquet"), load_norm_json(windows_dir / "norm.json")
    mu, sd = mean_std(norm, "inputs")
    Xs = ((ds.X.numpy() - mu) / sd).astype(np.float32)  # the float32 inputs the models see
    Yl = ds.Y.numpy()[:, -1]
    raw = load(tmp_path / "ridge_raw.pt")
    F = Xs.transpose(0, 2, 1).reshape(len(Xs), -1)  # channel-major window, as the model flattens it
    W, b = _numpy_ridge(F.astype(np.float64), Yl.astype(np.float64), raw.meta["ridge"]["alpha"])
    # 100 strongly correlated features: compare the fits (predictions), not the ill-conditioned weights
    got = F @ raw.module.weight.numpy().T.astype(np.float64) + raw.module.bias.numpy()
    np.testing.assert_allclose(got, F @ W.T + b, atol=2e-3)
    assert np.sqrt(np.mean((got - Yl) ** 2)) < 0.5 * Yl.std(0).mean()  # and the window carries the signal
    # the physics ridge: level, difference over 5 steps, speed squared, fitted here on the last steps
    phys = load(tmp_path / "ridge_physics.pt")
    last = Xs[:, -1]
    Fp = np.concatenate([last, last - Xs[:, -6], last[:, :1] ** 2], axis=1)
    Wp, bp = _numpy_ridge(Fp.astype(np.float64), Yl.astype(np.float64), phys.meta["ridge"]["alpha"])
    np.testing.assert_allclose(phys.module.weight.numpy(), Wp, atol=2e-4)
    # on the held-out drive, as predict@ runs it: the physics ridge beats the mean (throttle follows
    # acceleration), and its predictions are W f + b of the hand-built features
    tl = _drive(3, 1500)
    pred = predict_controller(phys, tl)
    X = (tl.select("speed_mps", "steer_rad").to_numpy() - mu) / sd
    past = np.concatenate([np.repeat(X[:1], 5, axis=0), X])[:-5]
    Fh = np.concatenate([X, X - past, X[:, :1] ** 2], axis=1)
    want = np.clip(Fh @ Wp.T + bp, [0, 0, -1], [1, 1, 1])
    np.testing.assert_allclose(pred.select("throttle_pred", "brake_pred", "torque_pred").to_numpy(), want,
                               atol=2e-4)
    y = tl["throttle"].to_numpy()
    rmse = float(np.sqrt(np.mean((pred["throttle_pred"].to_numpy() - y) ** 2)))
    assert rmse < 0.3 * float(np.std(y))


def test_fit_ridge_chooses_the_penalty_on_validation_windows():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(400, 10, 2)).astype(np.float32)
    Y = np.repeat((X[:, -1] @ [[1.0, 0.0, 0.5], [0.0, -1.0, 0.2]])[:, None], 10, axis=1)
    model = build("ridge", n_in=2, n_out=3, features="raw", length=10)
    got = fit_ridge(model, X, Y, np.arange(300), np.arange(300, 400))
    assert got["alpha"] == 1e-3  # noiseless targets: the least penalty tried wins
    y, _ = model(torch.from_numpy(X))
    np.testing.assert_allclose(y[:, -1].numpy(), Y[:, -1], atol=1e-3)


def test_smooth_noise_keeps_the_per_step_change():
    rng = np.random.default_rng(0)
    white = smooth_noise(rng, (200, 50, 2), 0.02, 1)
    slow = smooth_noise(rng, (200, 50, 2), 0.02, 500)
    assert abs(white.std() - 0.02) < 1e-3 and abs(slow.std() - 0.02) < 2e-3  # the same level of noise
    d_white = (white[:, 5:] - white[:, :-5]).std()
    d_slow = (slow[:, 5:] - slow[:, :-5]).std()
    assert d_white == pytest.approx(0.02 * np.sqrt(2), rel=0.05)
    assert d_slow == pytest.approx(0.02 * np.sqrt(2 * 5 / 500), rel=0.1)  # 10x less than white noise's


def test_vs_ridge_is_the_rmse_over_the_better_ridge_and_the_table_marks_losers():
    from pipeline.evaluate.open_loop import vs_ridge
    from pipeline.report.tables import LOSES, render_markdown, spec_by_name

    m = {"ridge_raw.human.rmse.mean": 0.04, "ridge_physics.human.rmse.mean": 0.05,
         "lstm5.huber.human.rmse.mean": 0.02, "conv.huber.human.rmse.mean": 0.05}
    got = vs_ridge(m, ["lstm5.huber", "conv.huber", "absent.row"])
    assert got == {"lstm5.huber.human.vs_ridge.mean": pytest.approx(0.5),
                   "conv.huber.human.vs_ridge.mean": pytest.approx(1.25)}
    assert vs_ridge({"lstm5.huber.human.rmse.mean": 0.02}, ["lstm5.huber"]) == {}  # no ridge evaluated
    table = {"lstm5.human.rmse.mean": 0.02, "lstm5.human.vs_ridge.mean": 0.5,
             "conv.human.rmse.mean": 0.05, "conv.human.vs_ridge.mean": 1.25,
             "ridge_raw.human.rmse.mean": 0.04}
    md = render_markdown(spec_by_name("table2"), table)
    conv = next(line for line in md.splitlines() if line.startswith("| Conv |"))
    lstm = next(line for line in md.splitlines() if line.startswith("| LSTM-5 |"))
    assert f"1.25{LOSES}" in conv and LOSES not in lstm
    assert "| ridge, raw window |" in md
