"""The study result (README, Train): one trained controller on the test drives of its dataset, two ways,
beside the mean and zero predictors and the simulator's noise floor, RMSE per target in its own units.

- windows: each test window (data/windows/<dataset>/test.parquet) run from the zero state, as in training;
  the error of its last step (every step also printed).
- causal run over each whole usable stretch of a test drive: with one state carried over all of it, and
  with the bounded context of the training window (two staggered states, pipeline.control), which is what
  the predict stage writes to data/predictions/ and the tables report.

`python -m bench.study_eval [--dataset kia] [--model lstm5-huber]` (after `dvc repro train@kia-lstm5-huber`;
with `baselines@kia` too, the ridge baselines run over the same drives are printed beside it)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import polars as pl


def _rmse(err: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(err.reshape(-1, err.shape[-1]) ** 2, axis=0))


def evaluate(root: Path, dataset: str, model_name: str) -> dict:
    from pipeline import models
    from pipeline.control.n2c_controller import run_sequence
    from pipeline.dataset.norm import load_norm_json, window_arrays
    from pipeline.evaluate.metrics import error_metrics
    from pipeline.evaluate.open_loop import noise_floor
    from pipeline.evaluate.predict import predict_controller

    m = models.load(root / "models" / dataset / f"{model_name}.pt")
    targets = list(m.meta["targets"])
    t_norm = load_norm_json(root / "data/windows" / dataset / "norm.json")["targets"]
    mean = np.array([t_norm[t]["mean"] for t in targets])
    w = pl.read_parquet(root / "data/windows" / dataset / "test.parquet")
    X, Y = window_arrays(w)
    P = run_sequence(m, X, context=None)  # windows of the training length: the context is the window
    drives = sorted(set(w["drive"]))
    out = {"targets": targets, "test_drives": drives, "test_windows": len(w),
           "best_epoch": m.meta["best_epoch"], "best_val_loss": m.meta["best_val_loss"],
           "epochs_run": len(m.meta["history"]),
           "windows_last_step": _rmse(P[:, -1:] - Y[:, -1:]), "windows_every_step": _rmse(P - Y),
           "mean_predictor": _rmse(mean - Y[:, -1:]), "zero_predictor": _rmse(-Y[:, -1:])}
    context = int(m.meta.get("context_steps") or X.shape[1])  # older model files: the window length
    timelines = {d: pl.read_parquet(root / f"data/timeline/{dataset}/drive={d}/part.parquet") for d in drives}
    for key, ctx in (("causal_run", None), ("bounded_run", context)):
        runs = [predict_controller(m, tl, where=d, context=ctx) for d, tl in timelines.items()]
        causal = error_metrics(pl.concat(runs, how="diagonal_relaxed"), targets)
        out[key] = np.array([causal[t]["rmse"] for t in targets])
    out["context_steps"] = context
    for name in ("ridge_raw", "ridge_physics"):  # baselines@'s linear floors, where that stage ran
        f = root / "models" / dataset / "baselines" / f"{name}.pt"
        if f.is_file():
            b = models.load(f)
            runs = [predict_controller(b, tl, where=d) for d, tl in timelines.items()]
            fit = error_metrics(pl.concat(runs, how="diagonal_relaxed"), targets)
            out[name] = np.array([fit[t]["rmse"] for t in targets])
    floor = noise_floor(root / "data/sim" / dataset, drives, targets)
    out["noise_floor"] = np.array([floor[f"noise_floor.human.rmse.{t}"] for t in targets]) if floor else None
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="kia")
    ap.add_argument("--model", default="lstm5-huber")
    ap.add_argument("--root", type=Path, default=Path("."))
    a = ap.parse_args(argv)
    r = evaluate(a.root, a.dataset, a.model)
    print(f"{a.dataset}/{a.model}: best validation loss {r['best_val_loss']:.3g} at epoch {r['best_epoch']} "
          f"of {r['epochs_run']}; {r['test_windows']:,} test windows of {', '.join(r['test_drives'])}")
    print(f"  {'RMSE':38s}" + "".join(f"{t:>10s}" for t in r["targets"]) + f"{'mean':>10s}")
    rows = [("model, test windows (last step)", "windows_last_step"),
            ("model, test windows (every step)", "windows_every_step"),
            ("model, run over each drive, one state", "causal_run"),
            ("model, run over each drive, bounded", "bounded_run"),
            ("mean predictor (training targets)", "mean_predictor"),
            ("zero predictor", "zero_predictor"), ("simulator noise floor", "noise_floor"),
            ("ridge, raw window, run over each drive", "ridge_raw"),
            ("ridge, physics features, run over each", "ridge_physics")]
    for label, key in rows:
        v = r.get(key)
        if v is not None:
            print(f"  {label:38s}" + "".join(f"{x:10.4f}" for x in v) + f"{np.mean(v):10.4f}")
    return r


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.exit(0)
