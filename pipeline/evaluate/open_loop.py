"""The evaluation of one dataset: every number of the paper's tables, recomputed from prediction files
(which this module also writes for what `predict@` does not run: noisy inputs, the unified framework,
the path-tracker pairs).

Metrics are a flat dict of dotted keys, `<row...>.<column>.<metric>.<target>`:
  <net>.<loss>.human.rmse.mean          a controller on the recorded speed and steering (Tables I-III)
  zero.human.rmse.throttle              the trivial baselines, and noise_floor.human.rmse.* on simulated data
  ridge_raw.human.rmse.mean             the linear baselines: ridge on the raw window, ridge_physics on
                                        acceleration, speed, speed squared, steering angle (and its rate)
  <net>.<loss>.human.std_ratio.throttle predicted throttle std / recorded (below ~0.5: near a constant)
  <net>.<loss>.human.vs_ridge.mean      the net's RMSE (mean) / the better ridge's: above 1, it loses to a
                                        linear model
  <net>.<loss>.seed1.human.rmse.mean    the same net retrained from seed 1 (train_seed@), and
  <net>.<loss>.seed_spread.human.rmse.mean  max - min over its seeds
  <net>.<loss>.<pair>.mae.mean          pair = pp_nn | mpc_nn (the tracker's command into the net)
  pid.<pair>.rmse.mean                  pair = pp_pid | mpc_pid (the same for every net)
  <net>.<loss>.noise.sigma0p5.rmse.mean Gaussian noise of std sigma on the standardised inputs
  <image>.image.rmse.speed_mps          the image models and their baselines (Tables IV-V)
  <image>.<net>.<loss>.unified.rmse.mean image -> speed, steering -> N2C (Table VI)
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from pipeline.evaluate.metrics import error_metrics

CONTROLLER_TARGETS = ("throttle", "brake", "torque")
IMAGE_TARGETS = ("speed_mps", "steer_rad")
BASELINE_MODELS = ("zero", "mean", "ridge_raw", "ridge_physics")
RIDGE_MODELS = ("ridge_raw", "ridge_physics")
IMAGE_BASELINES = {"image_zero": "zero", "image_mean": "mean"}


def sigma_key(sigma: float) -> str:
    """A dot-free key for a noise level (0.05 -> 'sigma0p05'): the metric keys are dotted paths."""
    return "sigma" + f"{sigma:g}".replace(".", "p").replace("-", "m")


def flat(prefix: str, m: Mapping[str, Any], targets: Sequence[str]) -> dict[str, float]:
    """`error_metrics` output as flat keys `<prefix>.rmse.<target|mean>` and `<prefix>.mae.<...>`."""
    out = {}
    for metric in ("rmse", "mae"):
        for t in (*targets, "mean"):
            out[f"{prefix}.{metric}.{t}"] = float(m[t][metric])
    return out


def row_key(model: str) -> str:
    """Model file stem -> metric row: 'lstm5-huber' -> 'lstm5.huber' (baselines, image nets unchanged)."""
    return model.replace("-", ".")


def vs_ridge(metrics: Mapping[str, float], rows: Iterable[str]) -> dict[str, float]:
    """`<row>.human.vs_ridge.mean`: each row's RMSE (mean over the targets) over the better of the ridge
    baselines' (RIDGE_MODELS) on the same drives; empty when no ridge was evaluated."""
    ridges = [metrics[k] for k in (f"{r}.human.rmse.mean" for r in RIDGE_MODELS) if k in metrics]
    best = min(ridges, default=math.nan)
    if not ridges or not best > 0:
        return {}
    return {f"{r}.human.vs_ridge.mean": metrics[f"{r}.human.rmse.mean"] / best for r in rows
            if f"{r}.human.rmse.mean" in metrics}


def std_ratio(pred: pl.DataFrame, target: str) -> float:
    """std of `<target>_pred` over std of `target` on the rows where both are finite: below ~0.5 a model's
    output is near a constant (a net collapsed to the mean); NaN where the recorded target is constant."""
    both = pred.select(pl.col(target).cast(pl.Float64), pl.col(f"{target}_pred").cast(pl.Float64)).drop_nans()
    both = both.drop_nulls()
    y, yhat = both[target].to_numpy(), both[f"{target}_pred"].to_numpy()
    sd = float(np.std(y)) if len(y) else 0.0
    return float(np.std(yhat)) / sd if sd > 0 else math.nan


def seed_spread(metrics: Mapping[str, float], models: Iterable[str]) -> dict[str, float]:
    """`<net>.<loss>.seed_spread.human.<metric>.mean`: max - min over the seeds of a net trained more than
    once (train@'s `<net>-<loss>`, seed 0, and train_seed@'s `<net>-<loss>-seed<N>`), for RMSE and MAE, with
    `...n_seeds`: the spread a retrain gives, to read every other row's differences against."""
    groups: dict[str, list[str]] = {}
    for m in models:
        base, _, seed = m.rpartition("-seed")
        if base and seed.isdigit():
            groups.setdefault(base, [base]).append(m)
    out: dict[str, float] = {}
    for base, members in sorted(groups.items()):
        for metric in ("rmse", "mae"):
            keys = (f"{row_key(m)}.human.{metric}.mean" for m in members)
            vals = [metrics[k] for k in keys if k in metrics]
            if len(vals) > 1:
                out[f"{row_key(base)}.seed_spread.human.{metric}.mean"] = max(vals) - min(vals)
                out[f"{row_key(base)}.seed_spread.human.n_seeds"] = float(len(vals))
    return out


def read_predictions(root: Path, model: str, drives: Iterable[str]) -> pl.DataFrame:
    """One model's predictions over the given drives (with a `drive` column)."""
    parts = []
    for d in drives:
        f = root / model / f"drive={d}" / "part.parquet"
        if not f.is_file():
            raise FileNotFoundError(f"{f}: no predictions of {model} for drive {d} (run predict@)")
        parts.append(pl.read_parquet(f).with_columns(pl.lit(d).alias("drive")))
    return pl.concat(parts, how="diagonal_relaxed")


def noisy_inputs(model, timeline: pl.DataFrame, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """The recorded inputs plus Gaussian noise of std `sigma` in standardised units (sigma * std)."""
    from pipeline.dataset.norm import mean_std

    names = list(model.meta["inputs"])
    X = timeline.select(pl.col(c).cast(pl.Float64) for c in names).to_numpy()
    norm = model.meta["norm"]
    _, std = mean_std({"inputs": {n: norm["inputs"][n] for n in names}, "targets": norm["targets"]},
                      "inputs")
    return (X + rng.normal(0.0, sigma, X.shape) * std).astype(np.float32)


def held_image_inputs(timeline: pl.DataFrame, image_pred: pl.DataFrame, names: Sequence[str]) -> np.ndarray:
    """Per timeline row, the image model's latest speed and steering prediction at or before it (a camera
    runs slower than the 50 Hz timeline: zero-order hold; before the first frame, the first prediction)."""
    cols = [f"{n}_pred" for n in names]
    pred = image_pred.select("t_ns", *cols).unique("t_ns", keep="first").sort("t_ns")
    joined = timeline.select("t_ns").join_asof(pred, on="t_ns", strategy="backward")
    joined = joined.with_columns(pl.col(c).fill_null(strategy="backward") for c in cols)
    if joined.select(pl.any_horizontal(pl.col(c).is_null() for c in cols).any()).item():
        raise ValueError("no image predictions on this drive to drive the unified framework with")
    return joined.select(cols).to_numpy().astype(np.float32)


def noise_floor(sim_root: Path, drives: Iterable[str], targets: Sequence[str]) -> dict[str, float] | None:
    """The simulator's noise floor (meta.yaml: noise_floor_rms_normalised) as RMSE per target, averaged
    over the test drives; None for recorded (non-simulated) data."""
    import yaml

    vals: dict[str, list[float]] = {t: [] for t in targets}
    for d in drives:
        meta = Path(sim_root) / d / "meta.yaml"
        if not meta.is_file():
            return None
        floor = (yaml.safe_load(meta.read_text(encoding="utf-8")) or {}).get("noise_floor_rms_normalised")
        if not floor:
            return None
        for t in targets:
            vals[t].append(float(floor.get(t, math.nan)))
    out = {f"noise_floor.human.rmse.{t}": float(np.sqrt(np.mean(np.square(v)))) for t, v in vals.items()}
    out["noise_floor.human.rmse.mean"] = float(np.mean([out[f"noise_floor.human.rmse.{t}"] for t in targets]))
    return out


def _write(df: pl.DataFrame, path: Path, meta: Mapping[str, Any]) -> None:
    from pipeline.evaluate.predict import write_predictions

    write_predictions(df, path, meta)


def evaluate_dataset(
    *,
    dataset: str,
    models_dir: Path,
    predictions_root: Path,
    timeline_root: Path,
    out_root: Path,
    test_drives: Sequence[str],
    sigmas: Sequence[float],
    noise_seed: int,
    unified_controllers: Sequence[str],
    sim_root: Path | None = None,
    pairs=None,
) -> dict[str, float]:
    """Every metric of one dataset (keys in the module docstring), from `predict@`'s files and the ones
    written here under out_root/{noise,unified}/<model>/.../drive=<d>/part.parquet.

    `pairs(model_or_None, timeline, drive) -> {pair: DataFrame}` adds the path-tracker pairs (None: none)."""
    from pipeline.evaluate.predict import controller_frame, run_controller
    from pipeline.models import load

    metrics: dict[str, float] = {}
    drives = sorted(test_drives)
    timelines = {d: pl.read_parquet(timeline_root / f"drive={d}" / "part.parquet") for d in drives}
    stems = sorted(p.stem for p in models_dir.glob("*.pt"))
    controllers = [s for s in stems if "-" in s]
    images = [s for s in stems if "-" not in s and s != "tracking"]  # tracking.pt: train_tracking@'s, driven
    for model in [*controllers, *BASELINE_MODELS]:
        pred = read_predictions(predictions_root, model, drives)
        metrics |= flat(f"{row_key(model)}.human", error_metrics(pred, CONTROLLER_TARGETS),
                        CONTROLLER_TARGETS)
        metrics[f"{row_key(model)}.human.std_ratio.throttle"] = std_ratio(pred, "throttle")
    metrics |= vs_ridge(metrics, [row_key(m) for m in controllers])
    metrics |= seed_spread(metrics, controllers)
    if sim_root is not None and (floor := noise_floor(sim_root, drives, CONTROLLER_TARGETS)):
        metrics |= floor
    for model in [*images, *IMAGE_BASELINES]:
        if not (predictions_root / model).is_dir():
            continue
        pred = read_predictions(predictions_root, model, drives)
        name = IMAGE_BASELINES.get(model, model)
        metrics |= flat(f"{name}.image", error_metrics(pred, IMAGE_TARGETS), IMAGE_TARGETS)
    loaded = {m: load(models_dir / f"{m}.pt") for m in controllers}
    for model in controllers:  # the noise study: every sigma of a drive in one batch
        lm = loaded[model]
        parts: dict[float, list[pl.DataFrame]] = {s: [] for s in sigmas}
        for k, d in enumerate(drives):
            tl = timelines[d]
            X = np.stack([noisy_inputs(lm, tl, s, np.random.default_rng([noise_seed, k, int(round(s * 1e6))]))
                          for s in sigmas])
            rows, t_run, pred = run_controller(lm, tl, inputs=X)
            for sigma, p in zip(sigmas, pred, strict=True):
                df = controller_frame(tl, rows, t_run, p, lm.meta["targets"])
                _write(df, out_root / "noise" / model / sigma_key(sigma) / f"drive={d}" / "part.parquet",
                       {"model": model, "sigma": sigma, "seed": noise_seed, "dataset": dataset})
                parts[sigma].append(df)
        for sigma in sigmas:
            m = error_metrics(pl.concat(parts[sigma]), CONTROLLER_TARGETS)
            metrics |= flat(f"{row_key(model)}.noise.{sigma_key(sigma)}", m, CONTROLLER_TARGETS)
    for image in images:  # the unified framework: image -> speed, steering (predict@'s files) -> N2C
        image_pred = {d: read_predictions(predictions_root, image, [d]).drop("drive") for d in drives}
        for model in unified_controllers:
            if model not in loaded:
                continue
            lm, parts = loaded[model], []
            for d in drives:
                tl = timelines[d]
                X = held_image_inputs(tl, image_pred[d], lm.meta["inputs"])
                df = _predict(lm, tl, X)
                _write(df, out_root / "unified" / f"{image}+{model}" / f"drive={d}" / "part.parquet",
                       {"image_model": image, "model": model, "dataset": dataset})
                parts.append(df)
            m = error_metrics(pl.concat(parts), CONTROLLER_TARGETS)
            metrics |= flat(f"{image}.{row_key(model)}.unified", m, CONTROLLER_TARGETS)
    if pairs is not None:
        for model in [*controllers, None]:
            key = row_key(model) if model else "pid"
            frames: dict[str, list[pl.DataFrame]] = {}
            for d in drives:
                for pair, df in pairs(loaded.get(model) if model else None, timelines[d], d).items():
                    name = model or "pid"
                    _write(df, out_root / "pairs" / name / pair / f"drive={d}" / "part.parquet",
                           {"model": name, "pair": pair, "dataset": dataset})
                    frames.setdefault(pair, []).append(df)
            for pair, parts in frames.items():
                metrics |= flat(f"{key}.{pair}", error_metrics(pl.concat(parts, how="diagonal_relaxed"),
                                                               CONTROLLER_TARGETS), CONTROLLER_TARGETS)
    return dict(sorted(metrics.items()))


def _predict(model, timeline: pl.DataFrame, X: np.ndarray) -> pl.DataFrame:
    from pipeline.evaluate.predict import predict_controller

    return predict_controller(model, timeline, inputs=X)


def tracker_pairs(train_timelines: Sequence[pl.DataFrame], vehicle_dir: str | Path, *,
                  tracker_params: Mapping[str, Mapping[str, Any]]):
    """The `pairs` callable of evaluate_dataset: PID gains tuned once per tracker on the TRAINING drives
    (pipeline.control.pairs.tune_gains), then per model and drive the paper's pairs: pp_nn and mpc_nn for
    a net, pp_pid and mpc_pid for None. Also returns the tuned gains (for the report)."""
    from pipeline.control.pairs import pair_predictions, tracker_commands, tune_gains
    from pipeline.control.path import VehicleGeometry

    geometry = VehicleGeometry.load(vehicle_dir)
    gains = {t: tune_gains(list(train_timelines), tracker=t, geometry=geometry,
                           tracker_params=tracker_params.get(t)) for t in ("pp", "mpc")}
    cache: dict[tuple[str, str], tuple] = {}  # a tracker's commands on a drive, for every controller

    def pairs(model, timeline: pl.DataFrame, drive: str) -> dict[str, pl.DataFrame]:
        out = {}
        for t in ("pp", "mpc"):
            if (drive, t) not in cache:
                cache[drive, t] = tracker_commands(timeline, t, geometry, tracker_params.get(t))
            kw = {"tracker": t, "geometry": geometry, "tracker_params": tracker_params.get(t),
                  "commands": cache[drive, t]}
            if model is not None:
                out[f"{t}_nn"] = pair_predictions(timeline, controller="nn", model=model, **kw)
            else:
                out[f"{t}_pid"] = pair_predictions(timeline, controller="pid", gains=gains[t], **kw)
        return out

    summary = {f"pid.{t}.{loop}.{k}": float(v) for t, g in gains.items() for loop, r in g.items()
               for k, v in (("kp", r.gains.kp), ("ki", r.gains.ki), ("kd", r.gains.kd), ("fit_rmse", r.rmse))}
    return pairs, summary
