"""Training throughput: the real loop (`pipeline.learn.loop.fit` over `SequenceBatches`, with and without the
training augmentations) against a bare torch loop over the same in-memory, already standardised tensors,
for each controller net at its default size. Windows/s in one run and their ratio (target >= 0.9).

`python -m bench.train_bench [--windows 2048] [--epochs 2] [--threads 2]`
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

TARGET = 0.9
INPUTS, TARGETS = ["speed_mps", "steer_rad"], ["throttle", "brake", "torque"]
NORM = {"inputs": {"speed_mps": {"mean": 10.0, "std": 3.0}, "steer_rad": {"mean": 0.0, "std": 0.2}},
        "targets": {t: {"mean": 0.0, "std": 1.0} for t in TARGETS}}


def _data(n: int, T: int = 50):
    rng = np.random.default_rng(0)
    X = (rng.normal(size=(n, T, 2)) * [3.0, 0.2] + [10.0, 0.0]).astype(np.float32)
    Y = rng.uniform(0, 1, size=(n, T, 3)).astype(np.float32)
    return X, Y


def bare_loop(net: str, X: np.ndarray, Y: np.ndarray, epochs: int, batch: int) -> float:
    """Windows/s of the plainest loop: pre-standardised tensors, randperm, Adam, MSE."""
    from pipeline import models

    torch.manual_seed(0)
    m = models.build(net, n_in=2, n_out=3)
    opt = torch.optim.Adam(m.parameters(), lr=0.008, eps=1e-7)
    x_all = torch.from_numpy((X - [10.0, 0.0]) / [3.0, 0.2]).float()
    y_all = torch.from_numpy(Y)
    m.train()
    t0 = time.perf_counter()
    for _ in range(epochs):
        perm = torch.randperm(len(x_all))
        for s in range(0, len(perm), batch):
            idx = perm[s:s + batch]
            opt.zero_grad(set_to_none=True)
            loss = torch.nn.functional.mse_loss(m(x_all[idx])[0], y_all[idx])
            loss.backward()
            opt.step()
    return epochs * len(X) / (time.perf_counter() - t0)


def real_loop(net: str, X: np.ndarray, Y: np.ndarray, epochs: int, batch: int, augment: bool) -> float:
    """Windows/s of pipeline.learn.loop.fit (checkpoint per epoch and validation included, no dvclive)."""
    import os

    from pipeline import models
    from pipeline.dataset.sequence_batches import SequenceAugment, SequenceBatches
    from pipeline.learn.loop import OptimConfig, fit

    os.environ["N2C_PROGRESS"] = "0"
    torch.manual_seed(0)
    m = models.build(net, n_in=2, n_out=3)
    idx = np.arange(len(X))
    train = SequenceBatches(X, Y, NORM, idx, inputs=INPUTS, targets=TARGETS, batch_size=batch,
                            augment=SequenceAugment() if augment else None)
    val = SequenceBatches(X[:64], Y[:64], NORM, np.arange(64), inputs=INPUTS, targets=TARGETS,
                          batch_size=256, shuffle=False)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        fit(m, train_epoch=train.epoch, n_train=len(X), val_batches=lambda: val.epoch(0),
            loss_fn=torch.nn.functional.mse_loss, optim=OptimConfig(epochs=epochs), live_dir=None,
            checkpoint=Path(tmp) / "c.ckpt", fingerprint="bench", log=lambda _m: None)
        return epochs * len(X) / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=2048)
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--nets", nargs="+", default=["lstm5", "conv_lstm", "conv"])
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    X, Y = _data(a.windows)
    out = {}
    print(f"training throughput, {a.windows} windows x 50 steps, batch 32, {a.epochs} epochs, "
          f"{a.threads} threads (target real/bare >= {TARGET})")
    for net in a.nets:
        bare_loop(net, X[:256], Y[:256], 1, 32)  # warm-up
        bare = bare_loop(net, X, Y, a.epochs, 32)
        plain = real_loop(net, X, Y, a.epochs, 32, augment=False)
        aug = real_loop(net, X, Y, a.epochs, 32, augment=True)
        out[net] = {"bare_windows_s": bare, "real_windows_s": plain, "real_augmented_windows_s": aug,
                    "ratio": plain / bare, "ratio_augmented": aug / bare}
        print(f"  {net:10s} bare {bare:8,.0f}/s  real {plain:8,.0f}/s ({plain / bare:.2f})  "
              f"real+augment {aug:8,.0f}/s ({aug / bare:.2f})  "
              f"{'ok' if plain / bare >= TARGET else 'BELOW TARGET'}")
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.exit(0)
