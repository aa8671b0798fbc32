"""The training loop and jobs: bit-identical weights for a seed, a run killed with SIGKILL resumes to the
same weights as an uninterrupted one, validation carved from training drives only, clear errors for
statistics fitted on test drives, and a net that actually learns an analytic controller."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch

from pipeline import models
from pipeline.dataset.norm import fit_norm, save_norm_json
from pipeline.dataset.windows import build_windows, write_windows

REPO = Path(__file__).resolve().parents[1]
RATE = 50.0


def _timeline(seed: int, seconds: float) -> pl.DataFrame:
    """A drive whose pedals are a known causal function of speed and steering (an analytic controller)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE)
    t = np.arange(n) / RATE
    speed = 8 + 4 * np.sin(2 * np.pi * t / 9 + seed) + rng.normal(0, 0.05, n)
    steer = 0.3 * np.sin(2 * np.pi * t / 5 + 2 * seed)
    throttle = np.clip(0.1 + 0.06 * (speed - 8), 0, 1)
    brake = np.clip(0.06 * (7 - speed), 0, 1)
    torque = np.clip(1.5 * steer, -1, 1)
    return pl.DataFrame({"t_ns": (1_600_000_000 * 10**9 + (t * 1e9).round()).astype(np.int64),
                         "segment": np.zeros(n, np.int32), "speed_mps": speed, "steer_rad": steer,
                         "throttle": throttle, "brake": brake, "torque": torque})


def write_test_windows(out: Path, seconds: tuple[float, float, float] = (90, 60, 30)) -> Path:
    """Windows of three analytic drives (a, b for training, c for test) with their statistics, in `out`
    (also the training benches' data: bench/train_parallel_bench.py)."""
    tl = {d: _timeline(i + 1, s) for i, (d, s) in enumerate(zip("abc", seconds, strict=True))}
    w = build_windows(tl, length=50, stride=10)
    train, test = w.filter(pl.col("drive") != "c"), w.filter(pl.col("drive") == "c")
    write_windows(train, test, fit_norm(train), out, meta={"length": 50, "stride": 10, "rate_hz": RATE})
    return out


@pytest.fixture(scope="module")
def windows_dir(tmp_path_factory) -> Path:
    return write_test_windows(tmp_path_factory.mktemp("windows"))


def _params(epochs: int = 3, **controller) -> dict:
    c = {"epochs": epochs, "patience": None, "batch_size": 32, "lr": 0.008, "decay": 1e-4, "adam_eps": 1e-7,
         "huber_delta": 1.0, "validation": {"block_s": 10.0, "val_every": 5, "gap_windows": 1},
         "augment": {"mirror": 0.5, "time_warp": 0.2, "noise_std": 0.02},
         "net": {"lstm5": {"units": [24, 16, 12, 8, 6]}, "conv": {"channels": [8, 8, 8, 8, 8]},
                 "conv_lstm": {"conv_channels": [8, 8], "units": [12, 8, 8, 6]}}}
    c.update(controller)
    return {"seed": 7, "threads": 1, "device": "cpu", "controller": c}


def _train(windows_dir: Path, out: Path, net: str = "lstm5", loss: str = "huber", **kw):
    from pipeline.learn.jobs import train_controller

    return train_controller(windows_dir, out / f"{net}-{loss}.pt", dataset="t", net=net, loss=loss,
                            params=kw.pop("params", _params()), live_dir=out / "live",
                            checkpoint=out / "ckpt" / f"{net}-{loss}.ckpt", **kw)


def _state(path: Path) -> dict[str, torch.Tensor]:
    return models.load(path).module.state_dict()


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.mark.parametrize("net", ["lstm5", "conv"])
def test_same_seed_gives_bit_identical_weights(windows_dir, tmp_path, net):
    _train(windows_dir, tmp_path / "1", net=net, params=_params(epochs=2))
    _train(windows_dir, tmp_path / "2", net=net, params=_params(epochs=2))
    a, b = _state(tmp_path / "1" / f"{net}-huber.pt"), _state(tmp_path / "2" / f"{net}-huber.pt")
    _assert_same(a, b)
    # the whole file, not only the weights: DVC hashes it, so a rerun must not change a byte
    one, two = (tmp_path / d / f"{net}-huber.pt" for d in ("1", "2"))
    assert one.read_bytes() == two.read_bytes()
    p = _params(epochs=2)
    p["seed"] = 8
    _train(windows_dir, tmp_path / "3", net=net, params=p)
    c = _state(tmp_path / "3" / f"{net}-huber.pt")
    assert any(not torch.equal(a[k], c[k]) for k in a), "another seed must give other weights"


_KILL_SCRIPT = """
import os, signal, sys, json
from pathlib import Path
sys.path.insert(0, {repo!r})
from pipeline.learn.jobs import train_controller
params = json.loads({params!r})
kill_after = int(sys.argv[1])
def on_epoch(e):
    if e == kill_after:
        os.kill(os.getpid(), signal.SIGKILL)  # no clean-up of any kind, as a killed machine
out = Path({out!r})
train_controller(Path({wdir!r}), out / "lstm5-mse.pt", dataset="t", net="lstm5", loss="mse", params=params,
                 live_dir=out / "live", checkpoint=out / "ckpt" / "lstm5-mse.ckpt", on_epoch=on_epoch)
"""


def test_wall_time_goes_to_the_timing_log_not_the_model_file(windows_dir, tmp_path):
    import json

    r = _train(windows_dir, tmp_path, net="conv", params=_params(epochs=1), timing_log=tmp_path / "t.json")
    log = json.loads((tmp_path / "t.json").read_text())
    assert log["train_time_s"] == round(r.train_time_s, 3) > 0 and log["epochs_run"] == 1
    assert "train_time_s" not in models.load(tmp_path / "conv-huber.pt").meta


def test_killed_training_resumes_to_the_same_weights(windows_dir, tmp_path):
    params = _params(epochs=4)
    straight = tmp_path / "straight"
    _train(windows_dir, straight, net="lstm5", loss="mse", params=params)
    killed = tmp_path / "killed"
    script = tmp_path / "run.py"
    script.write_text(_KILL_SCRIPT.format(repo=str(REPO), params=json.dumps(params), out=str(killed),
                                          wdir=str(windows_dir)))
    env = {**os.environ, "N2C_PROGRESS": "0"}
    r = subprocess.run([sys.executable, str(script), "1"], env=env, capture_output=True, text=True)
    assert r.returncode == -9, r.stderr  # killed after epoch 2's checkpoint
    ckpt = killed / "ckpt" / "lstm5-mse.ckpt"
    assert ckpt.is_file() and not (killed / "lstm5-mse.pt").exists()
    assert int(torch.load(ckpt, weights_only=True)["epoch"]) == 1
    r = subprocess.run([sys.executable, str(script), "-1"], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "resuming after epoch 2" in r.stderr
    assert not ckpt.exists(), "a finished training removes its checkpoint"
    _assert_same(_state(straight / "lstm5-mse.pt"), _state(killed / "lstm5-mse.pt"))
    a, b = models.load(straight / "lstm5-mse.pt").meta, models.load(killed / "lstm5-mse.pt").meta
    assert [h["val_loss"] for h in a["history"]] == [h["val_loss"] for h in b["history"]]
    # the dvclive curves of the resumed run are whole (epochs 1-4, replayed ones included)
    tsv = (killed / "live" / "plots" / "metrics" / "val_loss.tsv").read_text().splitlines()
    assert len(tsv) == 1 + 4


def test_checkpoint_of_other_params_is_not_resumed(windows_dir, tmp_path):
    from pipeline.learn.loop import fingerprint

    assert fingerprint("x", {"lr": 0.008}) != fingerprint("x", {"lr": 0.004})
    out = tmp_path / "o"
    (out / "ckpt").mkdir(parents=True)
    torch.save({"format": "n2c-checkpoint", "fingerprint": "other"}, out / "ckpt" / "conv-mse.ckpt")
    r = _train(windows_dir, out, net="conv", loss="mse", params=_params(epochs=1))
    assert r.resumed_from is None and r.epochs_run == 1


def test_validation_is_carved_from_training_drives_with_a_gap(windows_dir, tmp_path):
    from pipeline.learn.jobs import controller_split, load_training_windows

    ds, _ = load_training_windows(windows_dir)
    tr, va = controller_split(ds, _params()["controller"]["validation"])
    assert set(ds.drive[va]) <= {"a", "b"} and len(va) > 0 and len(tr) > len(va)
    assert not set(tr) & set(va)
    window_ns = 50 / RATE * 1e9
    for d in ("a", "b"):
        t_tr = ds.t0_ns[tr][ds.drive[tr] == d]
        t_va = ds.t0_ns[va][ds.drive[va] == d]
        gap = np.abs(t_tr[:, None] - t_va[None, :]).min()
        assert gap >= 2 * window_ns, "a training window within one window length of a validation window"
    r = _train(windows_dir, tmp_path, net="conv", loss="mse", params=_params(epochs=1))
    meta = models.load(tmp_path / "conv-mse.pt").meta
    assert meta["train_drives"] == ["a", "b"] and meta["val_windows"] == len(va)
    assert r.best_val_loss == pytest.approx(meta["best_val_loss"])


def test_norm_fitted_on_test_drives_is_refused(windows_dir, tmp_path):
    bad = tmp_path / "w"
    bad.mkdir()
    for f in ("train.parquet", "test.parquet"):
        (bad / f).write_bytes((windows_dir / f).read_bytes())
    norm = json.loads((windows_dir / "norm.json").read_text())
    norm["fitted_on"]["drives"] = ["c"]
    save_norm_json(norm, bad / "norm.json")
    with pytest.raises(ValueError, match=r"norm\.json.*fitted on.*training drives only"):
        _train(bad, tmp_path / "o", net="conv", loss="mse", params=_params(epochs=1))


def test_a_net_that_does_not_fit_the_windows_is_refused(windows_dir, tmp_path):
    p = _params(epochs=1)
    p["controller"]["net"]["conv"] = {"n_in": 3}
    with pytest.raises(ValueError, match=r"train\.parquet: windows of 2 inputs .* n_in=3"):
        _train(windows_dir, tmp_path, net="conv", loss="mse", params=p)


def test_lstm_learns_more_than_the_mean(windows_dir, tmp_path):
    """On an analytic controller the small LSTM must beat the mean predictor on held-out windows."""
    from pipeline.control.n2c_controller import run_sequence
    from pipeline.dataset.windows import WindowDataset

    p = _params(epochs=12)
    p["controller"]["augment"] = {"mirror": 0.0, "time_warp": 0.0, "noise_std": 0.0}
    _train(windows_dir, tmp_path, net="lstm5", loss="mse", params=p)
    model = models.load(tmp_path / "lstm5-mse.pt")
    test = WindowDataset(windows_dir / "test.parquet")
    X, Y = test.X.numpy(), test.Y.numpy()
    pred = run_sequence(model, X)
    mean = np.array([model.meta["norm"]["targets"][t]["mean"] for t in model.meta["targets"]])
    rmse_net = np.sqrt(((pred - Y)[:, 10:] ** 2).mean())
    rmse_mean = np.sqrt(((mean - Y)[:, 10:] ** 2).mean())
    assert rmse_net < 0.8 * rmse_mean, (rmse_net, rmse_mean)


def test_keras_time_based_decay():
    from pipeline.learn.loop import OptimConfig

    o = OptimConfig(lr=0.008, decay=1e-4)
    assert o.lr_at(0) == 0.008
    assert o.lr_at(10_000) == pytest.approx(0.004)


def test_by_dataset_overrides_merge_key_by_key():
    from pipeline.learn.jobs import dataset_params

    c = {"lr": 0.008, "epochs": 8, "augment": {"mirror": 0.5, "noise_std": 0.02},
         "by_dataset": {"u": {"lr": 0.001, "augment": {"noise_std": 0.0}}}}
    assert dataset_params(c, "u") == {"lr": 0.001, "epochs": 8, "augment": {"mirror": 0.5, "noise_std": 0.0}}
    assert dataset_params(c, "k") == {"lr": 0.008, "epochs": 8, "augment": {"mirror": 0.5, "noise_std": 0.02}}
    assert "by_dataset" not in dataset_params({"lr": 1.0, "by_dataset": None}, "u")
    # by_net after by_dataset: the net's own keys win, the other nets keep the dataset's
    v = {"lr": 0.003, "epochs": 12, "by_dataset": {"u": {"lr": 0.002, "frame_stride": 4}},
         "by_net": {"pilotnet": {"lr": 0.0015, "epochs": 16}, "vision": {}}}
    assert dataset_params(v, "u", "pilotnet") == {"lr": 0.0015, "epochs": 16, "frame_stride": 4}
    assert dataset_params(v, "u", "vision") == {"lr": 0.002, "epochs": 12, "frame_stride": 4}
    assert dataset_params(v, "k", "pilotnet") == {"lr": 0.0015, "epochs": 16}
    assert "by_net" not in dataset_params(v, "k")


def test_a_net_with_features_records_their_scale_from_the_training_windows(windows_dir, tmp_path):
    from pipeline.dataset.norm import load_norm_json, mean_std
    from pipeline.dataset.windows import WindowDataset
    from pipeline.learn.jobs import controller_split, train_controller

    p = _params(epochs=1)
    p["controller"]["features"] = {"lags": [5]}
    out = tmp_path / "conv.pt"
    train_controller(windows_dir, out, dataset="t", net="conv", loss="mse", params=p, live_dir=None,
                     checkpoint=tmp_path / "c.ckpt")
    m = models.load(out)
    ds, norm = WindowDataset(windows_dir / "train.parquet"), load_norm_json(windows_dir / "norm.json")
    train_idx, _ = controller_split(ds, p["controller"]["validation"])
    mu, sd = mean_std(norm, "inputs")
    X = (ds.X.numpy()[train_idx] - mu) / sd
    d = (X[:, 5:] - X[:, :-5]).reshape(-1, X.shape[2])
    np.testing.assert_allclose(m.config["features"]["scale"], 1 / d.std(axis=0), rtol=1e-4)
    assert m.config["features"]["lags"] == [5] and m.module.features.out_features == 4


def test_set_determinism_turns_on_deterministic_kernels_without_loading_inductor():
    """set_determinism sets torch's deterministic-algorithms switch (torch reports it on, and an op with no
    deterministic kernel would raise) without importing torch._inductor, which torch's public setter loads
    only for torch.compile; checked in a fresh interpreter."""
    import subprocess
    import sys

    code = ("import sys, torch\n"
            "from pipeline.learn.loop import set_determinism\n"
            "assert not torch.are_deterministic_algorithms_enabled()\n"
            "set_determinism(1)\n"
            "print(torch.are_deterministic_algorithms_enabled(),"
            " torch.is_deterministic_algorithms_warn_only_enabled(),"
            " 'torch._inductor' in sys.modules, torch.get_num_threads())\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    out = proc.stdout.split()
    assert out == ["True", "False", "False", "1"]
