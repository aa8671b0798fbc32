"""Data-parallel training (`train.workers`): one worker against two launched by torchrun and by Ray Train,
the controller nets at their default sizes on the analytic windows of tests/test_train.py. Prints wall
time (launch included), training windows/s, and how far the two-worker validation loss is from one
worker's, beside how far one worker on one thread is (rounding alone: another order of float sums);
for a net with dropout (conv), the seed-to-seed spread that its per-worker masks fall within.

`python -m bench.train_parallel_bench [--seconds 600] [--epochs 2] [--seeds 3]`
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import sys
import tempfile
import time
from pathlib import Path


def _params(epochs: int, workers: int, parallel: str, seed: int = 0) -> dict:
    c = {"epochs": epochs, "patience": None, "batch_size": 32, "lr": 0.008, "decay": 1e-4, "adam_eps": 1e-7,
         "huber_delta": 1.0, "validation": {"block_s": 20.0, "val_every": 5, "gap_windows": 1},
         "augment": {"mirror": 0.5, "time_warp": 0.2, "noise_std": 0.02}, "net": {}}
    return {"seed": seed, "threads": 2, "device": "cpu", "workers": workers, "parallel": parallel,
            "controller": c}


@contextlib.contextmanager
def _quiet_stderr():
    """The training logs (of this process and the workers it launches) out of the bench's table."""
    sys.stderr.flush()
    saved = os.dup(2)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def _train(windows: Path, out: Path, net: str, params: dict):
    from pipeline.learn.jobs import train_controller

    t0 = time.perf_counter()
    with _quiet_stderr():
        r = train_controller(windows, out / "m.pt", dataset="bench", net=net, loss="huber", params=params,
                             live_dir=None, checkpoint=out / "ckpt")
    return r, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="length of the longest training drive")
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=3, help="seeds for the dropout spread (conv)")
    args = ap.parse_args(argv)
    os.environ.setdefault("N2C_PROGRESS", "0")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.test_train import write_test_windows

    launchers = ["torch"] + (["ray"] if importlib.util.find_spec("ray") else [])
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="n2c-ddp-bench-") as tmp:
        tmp = Path(tmp)
        s = args.seconds
        windows = write_test_windows(tmp / "windows", (s, 2 * s / 3, s / 3))
        print(f"data-parallel training bench: {args.epochs} epochs, {os.cpu_count()} CPUs, threads 2 "
              "(one worker) or 1 each (two)")
        for net in ("lstm5", "conv"):
            r1, wall1 = _train(windows, tmp / f"{net}-1", net, _params(args.epochs, 1, "torch"))
            rate1 = _rate(r1)
            print(f"  {net:6s} 1 worker          wall {wall1:6.1f} s  {rate1:7,.0f} windows/s  "
                  f"val_loss {r1.best_val_loss:.6g}", flush=True)
            results[net] = {"1": {"wall_s": wall1, "windows_per_s": rate1, "val_loss": r1.best_val_loss}}
            one = _params(args.epochs, 1, "torch")
            one["threads"] = 1  # the control: how far rounding alone (another sum order) moves the loss
            r0, wall0 = _train(windows, tmp / f"{net}-1t", net, one)
            rel0 = abs(r0.best_val_loss / r1.best_val_loss - 1)
            print(f"  {net:6s} 1 worker, 1 thread wall {wall0:6.1f} s  {_rate(r0):7,.0f} windows/s "
                  f"({_rate(r0) / rate1:.2f}x)  val_loss {r0.best_val_loss:.6g} (rel. diff {rel0:.1e})",
                  flush=True)
            results[net]["1-thread"] = {"wall_s": wall0, "windows_per_s": _rate(r0),
                                        "val_loss": r0.best_val_loss, "rel_diff": rel0}
            for launcher in launchers:
                r2, wall2 = _train(windows, tmp / f"{net}-2{launcher}", net,
                                   _params(args.epochs, 2, launcher))
                rate2, rel = _rate(r2), abs(r2.best_val_loss / r1.best_val_loss - 1)
                print(f"  {net:6s} 2 workers ({launcher:5s}) wall {wall2:6.1f} s  {rate2:7,.0f} windows/s "
                      f"({rate2 / rate1:.2f}x)  val_loss {r2.best_val_loss:.6g} (rel. diff {rel:.1e})",
                      flush=True)
                results[net][f"2-{launcher}"] = {"wall_s": wall2, "windows_per_s": rate2,
                                                 "val_loss": r2.best_val_loss, "rel_diff": rel}
        spread = {1: [], 2: []}
        for workers in (1, 2):
            for seed in range(args.seeds):
                r, _ = _train(windows, tmp / f"seed{workers}-{seed}", "conv",
                              _params(args.epochs, workers, "torch", seed))
                spread[workers].append(r.best_val_loss)
        print("  conv (dropout 0.2) val_loss over seeds 0.." f"{args.seeds - 1}: 1 worker "
              + ", ".join(f"{v:.5g}" for v in spread[1]) + "; 2 workers "
              + ", ".join(f"{v:.5g}" for v in spread[2]), flush=True)
        results["conv_dropout_seeds"] = spread
    return results


def _rate(r) -> float:
    """Training windows/s over the epochs' own time (validation and checkpoints included, launch not)."""
    return r.extra["windows_trained"] / r.train_time_s


if __name__ == "__main__":
    main(sys.argv[1:])
