"""What `train_tracking@<dataset>` runs: the tracking N2C (pipeline.models.tracking) on hindsight samples
of the TRAINING drives' timelines (pipeline.dataset.tracking), with the common fit loop (Adam with Keras
decay, time-block validation, early stopping, an atomic checkpoint per epoch) -> one model file.

Loss: MSE on standardised targets (each of throttle, brake, torque divided by its training std, so the
rarely used brake weighs as much as the throttle). Validation: every val_every-th block of block_s
seconds of each training drive; a training sample whose span (history + horizon) could overlap a
validation sample's is dropped (gap = the span). Test drives are never read.

Closed-loop robustness knobs (`augment`, training batches only, seeded by (seed, epoch)):
- history_noise_mps / history_noise_rad: white noise on the measured history (sensor noise);
- hold_steer: the probability that a sample's desired steering is replaced by one value held over its
  steer offsets (the one at hold_steer_step): the closed loop's desired steering is the tracker's one
  command, held, not a trajectory (a no-op with a single steer offset).
"""

from __future__ import annotations

import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline import models
from pipeline.dataset.splits import time_block_split
from pipeline.dataset.tracking import (
    TRACKING_INPUTS,
    TRACKING_TARGETS,
    future_offsets,
    hindsight_samples,
    history_offsets,
)
from pipeline.learn.jobs import _save_trained
from pipeline.learn.loop import FitResult, OptimConfig, fingerprint, fit, select_device, set_determinism

FORMAT_TAG = "n2c-train-tracking-1"  # part of the checkpoint fingerprint: bump when the meaning changes


def tracking_offsets(p: Mapping[str, Any]) -> dict[str, list[int]]:
    """{history_offsets, speed_offsets, steer_offsets} of train.tracking's history / horizon knobs."""
    return {"history_offsets": history_offsets(int(p["history_steps"]), int(p["history_stride"])),
            "speed_offsets": future_offsets(int(p["speed_horizon_steps"]), int(p["speed_stride"])),
            "steer_offsets": future_offsets(int(p["steer_horizon_steps"]), int(p["steer_stride"]))}


def timeline_files(timeline_root: Path, drives: Sequence[str]) -> dict[str, list[Path]]:
    """{drive: its timeline Parquet files} (data/timeline/<ds>/drive=<d>/), sorted by drive."""
    out = {}
    for d in sorted(drives):
        files = sorted((Path(timeline_root) / f"drive={d}").glob("*.parquet"))
        if not files:
            raise FileNotFoundError(f"{timeline_root}/drive={d}/: no timeline (run timeline@ first)")
        out[d] = files
    return out


def load_samples(files: Mapping[str, Sequence[Path]], offsets: Mapping[str, Sequence[int]]
                 ) -> dict[str, np.ndarray]:
    """The hindsight samples of the drives' timeline files, concatenated, with a "drive" array (the
    drive's index in `files` per sample)."""
    import polars as pl

    parts = []
    for i, fs in enumerate(files.values()):
        s = hindsight_samples(pl.concat([pl.read_parquet(f) for f in fs]), **offsets)
        s["drive"] = np.full(len(s["Y"]), i, dtype=np.int64)
        parts.append(s)
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    if not len(out["Y"]):
        raise ValueError(f"drives {sorted(files)}: no usable stretch is longer than a sample's span "
                         "(train.tracking history_steps + the longer horizon)")
    return out


def augment_batch(x: np.ndarray, rng: np.random.Generator, n_hist: int, n_speed: int,
                  a: Mapping[str, Any], hold_index: int) -> np.ndarray:
    """A training batch with the `augment` perturbations applied (a copy; see the module docstring)."""
    x = x.copy()
    nv, ns = float(a.get("history_noise_mps", 0.0)), float(a.get("history_noise_rad", 0.0))
    if nv > 0:
        x[:, :n_hist] += rng.normal(0.0, nv, (len(x), n_hist)).astype(np.float32)
    if ns > 0:
        x[:, n_hist:2 * n_hist] += rng.normal(0.0, ns, (len(x), n_hist)).astype(np.float32)
    p = float(a.get("hold_steer", 0.0))
    if p > 0:
        held = rng.random(len(x)) < p
        steer = x[held, 2 * n_hist + n_speed:]
        x[held, 2 * n_hist + n_speed:] = steer[:, [hold_index]]
    return x


def train_tracking(timeline_root: str | Path, out: str | Path, *, dataset: str, train_drives: Sequence[str],
                   params: Mapping[str, Any], rate_hz: float, checkpoint: str | Path,
                   live_dir: str | Path | None = None, timing_log: str | Path | None = None) -> FitResult:
    """Train the tracking N2C on `train_drives` of `timeline_root` and write the model file `out`.

    `params`: params.yaml's `train` group as the stage declares it (seed, device, tracking: its own
    `threads`, since a net this small only loses by waiting on a second thread);
    rate_hz: the timelines' rate (the offsets are steps of it; the model file records it)."""
    p, seed = params["tracking"], int(params["seed"])
    set_determinism(int(p["threads"]))
    device = select_device(params.get("device", "auto"))
    offs = tracking_offsets(p)
    hist, steer = offs["history_offsets"], offs["steer_offsets"]
    files = timeline_files(Path(timeline_root), train_drives)
    s = load_samples(files, offs)
    span_s = (max([*offs["speed_offsets"], *steer]) - min(hist)) / float(rate_hz)
    val = p["validation"]
    train_idx, val_idx = time_block_split(s["t_ns"], s["drive"], block_s=float(val["block_s"]),
                                          val_every=int(val["val_every"]), gap_s=span_s)
    config = {**offs, "hidden": [int(h) for h in p["hidden"]], "activation": str(p["activation"]),
              "n_out": len(TRACKING_TARGETS)}
    torch.manual_seed(seed)
    module = models.build("tracking", **config)
    X, Y = s["X"], s["Y"]
    module.set_scaling(X[train_idx], Y[train_idx])
    y_sd = module.target_std.clone()
    aug = dict(p.get("augment") or {})
    hold_step = int(aug.get("hold_steer_step", steer[0]))
    if hold_step not in steer:
        raise ValueError(f"train.tracking.augment.hold_steer_step {hold_step} is not a steer offset {steer}")
    batch, n_speed = int(p["batch_size"]), len(offs["speed_offsets"])

    def train_epoch(epoch: int) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        rng = np.random.default_rng([seed, epoch])
        order = train_idx[rng.permutation(len(train_idx))]
        for i in range(0, len(order), batch):
            j = order[i:i + batch]
            xb = augment_batch(X[j], rng, len(hist), n_speed, aug, steer.index(hold_step))
            yield torch.from_numpy(xb), torch.from_numpy(Y[j])

    def val_batches() -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        for i in range(0, len(val_idx), 4096):
            j = val_idx[i:i + 4096]
            yield torch.from_numpy(X[j]), torch.from_numpy(Y[j])

    def loss_fn(pred: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return (((pred - y) / y_sd) ** 2).mean()

    optim = OptimConfig(lr=float(p["lr"]), decay=float(p["decay"]), eps=float(p["adam_eps"]),
                        epochs=int(p["epochs"]), patience=p.get("patience"), seed=seed)
    print(f"{dataset}/tracking: {models.count_parameters(module):,} parameters, {len(train_idx):,} training "
          f"and {len(val_idx):,} validation samples (of {len(Y):,}), offsets {offs}", file=sys.stderr)
    result = fit(module, train_epoch=train_epoch, n_train=len(train_idx), val_batches=val_batches,
                 loss_fn=loss_fn, optim=optim, checkpoint=checkpoint, live_dir=live_dir, device=device,
                 desc=f"{dataset}/tracking",
                 fingerprint=fingerprint(FORMAT_TAG, config, dict(p), seed, *(f for fs in files.values()
                                                                              for f in fs)))
    _save_trained(out, module, "tracking", config, params, result, device, timing_log=timing_log,
                  dataset=dataset, model="tracking", kind="tracking", inputs=list(TRACKING_INPUTS),
                  targets=list(TRACKING_TARGETS), **offs, rate_hz=float(rate_hz),
                  train_drives=sorted(train_drives), train_samples=len(train_idx), val_samples=len(val_idx))
    return result
