"""Data-parallel training (`train.workers > 1`): two workers launched by torchrun (and by Ray Train) give
the validation loss and weights of one worker within float rounding, Ray Train and torchrun give the same
weights, and a failing worker's error reaches the caller. The windows are tests/test_train.py's."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline import models
from pipeline.learn.parallel import Shard
from tests.test_train import _params, write_test_windows

# What two workers may differ from one by: the order of floating-point sums (gradients all-reduced,
# validation added up per worker). Measured ~1e-7 relative after 3 epochs; a wrong share (a window
# trained twice or never, a gradient not averaged) moves the loss by percent (the seed-to-seed spread).
RTOL = 1e-4


@pytest.fixture(scope="module")
def windows_dir(tmp_path_factory) -> Path:
    return write_test_windows(tmp_path_factory.mktemp("windows"))


def _train(windows_dir: Path, out: Path, net: str, workers: int, parallel: str = "torch", seed: int = 7,
           **net_cfg):
    from pipeline.learn.jobs import train_controller

    p = _params(3)
    p.update(workers=workers, parallel=parallel, threads=2, seed=seed)
    if net_cfg:
        p["controller"]["net"][net] = {**p["controller"]["net"][net], **net_cfg}
    r = train_controller(windows_dir, out / "m.pt", dataset="t", net=net, loss="huber", params=p,
                         live_dir=out / "live", checkpoint=out / "ckpt")
    return r, models.load(out / "m.pt").module.state_dict()


@pytest.fixture(scope="module")
def lstm_runs(windows_dir, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ddp")
    return {w: _train(windows_dir, tmp / f"w{w}", "lstm5", w) for w in (1, 2)}


def test_shares_cover_a_batch_once_and_differ_by_at_most_one():
    for n in (0, 1, 5, 32, 33):
        for world in (1, 2, 3, 4):
            parts = [Shard(r, world).part(n) for r in range(world)]
            idx = np.concatenate([np.arange(n)[s] for s in parts])
            assert idx.tolist() == list(range(n))
            sizes = [s.stop - s.start for s in parts]
            assert max(sizes) - min(sizes) <= 1


def test_two_workers_give_the_validation_loss_of_one(lstm_runs, windows_dir, tmp_path):
    (r1, w1), (r2, w2) = lstm_runs[1], lstm_runs[2]
    assert r2.best_val_loss == pytest.approx(r1.best_val_loss, rel=RTOL)
    for h1, h2 in zip(r1.history, r2.history, strict=True):
        assert h2["loss"] == pytest.approx(h1["loss"], rel=RTOL)
        assert h2["val_loss"] == pytest.approx(h1["val_loss"], rel=RTOL)
    for k in w1:
        assert torch.allclose(w1[k], w2[k], rtol=1e-3, atol=1e-5), k
    # the tolerance is far below what another run gives: another seed moves the loss by far more
    other, _ = _train(windows_dir, tmp_path / "seed", "lstm5", 1, seed=8)
    assert abs(other.best_val_loss - r1.best_val_loss) > 100 * RTOL * r1.best_val_loss


def test_conv_layers_data_parallel_without_dropout_match_one_worker(windows_dir, tmp_path):
    """Dropout masks are drawn per worker (so a net with dropout trains as another equally valid run);
    without it the conv net's two-worker run is the one-worker run within rounding."""
    r1, _ = _train(windows_dir, tmp_path / "c1", "conv", 1, dropout=0.0)
    r2, _ = _train(windows_dir, tmp_path / "c2", "conv", 2, dropout=0.0)
    assert r2.best_val_loss == pytest.approx(r1.best_val_loss, rel=RTOL)


def test_ray_train_gives_the_weights_torchrun_gives(lstm_runs, windows_dir, tmp_path):
    pytest.importorskip("ray.train.torch")
    r, w = _train(windows_dir, tmp_path / "ray", "lstm5", 2, parallel="ray")
    _, w_torch = lstm_runs[2]
    assert w.keys() == w_torch.keys()
    for k in w:
        assert torch.equal(w[k], w_torch[k]), k
    assert r.best_val_loss == lstm_runs[2][0].best_val_loss


def test_a_failing_worker_names_its_error(windows_dir, tmp_path):
    with pytest.raises(RuntimeError, match=r"train worker \d of 2: ValueError: .*n_in=5"):
        _train(windows_dir, tmp_path / "bad", "lstm5", 2, n_in=5)
    assert not (tmp_path / "bad" / "m.pt").exists()


def test_an_unknown_launcher_is_refused(windows_dir, tmp_path):
    with pytest.raises(ValueError, match="train.parallel is 'mpi'; known: torch, ray"):
        _train(windows_dir, tmp_path / "x", "lstm5", 2, parallel="mpi")


def test_ray_train_without_ray_names_the_extra(windows_dir, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(RuntimeError, match=r"optional extra: pip install -e '\.\[ray\]'"):
        _train(windows_dir, tmp_path / "noray", "lstm5", 2, parallel="ray")
    assert not (tmp_path / "noray" / "m.pt").exists()
