"""What the training stages run: a controller net on a dataset's windows, an image net on its camera
frames, and the trivial baselines; each ends in one model file (`pipeline.models.save`).

Validation is carved from the training drives by time blocks with a gap (`dataset.splits`), never from
the test drives and never by random windows. Controllers learn raw targets (throttle, brake in [0, 1],
torque in [-1, 1]: their tanh output range) from standardised inputs; image nets learn standardised
speed and steering angle (the paper's MSE(speed) + MSE(steer) on normalised targets).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline import models
from pipeline.dataset.norm import load_norm_json
from pipeline.dataset.splits import time_block_split
from pipeline.learn.loop import FitResult, OptimConfig, fingerprint, fit, select_device, set_determinism
from pipeline.learn.parallel import Shard

LOSSES = ("mse", "huber")
FORMAT_TAG = "n2c-train-1"  # part of every checkpoint fingerprint: bump when the loop's meaning changes
IMAGE_FORMAT_TAG = "n2c-train-image-2"  # ... and of the image nets' (2: precise BN, no short last batch)
PRECISE_BN_DEFAULTS = {"enabled": True, "max_frames": 2048, "batch_size": 64}


def loss_function(name: str, huber_delta: float = 1.0):
    """MSE or Huber (smooth-L1 with delta) averaged over every element."""
    if name == "mse":
        return torch.nn.functional.mse_loss
    if name == "huber":
        return lambda p, y: torch.nn.functional.huber_loss(p, y, delta=huber_delta)
    raise ValueError(f"unknown loss {name!r}; known: {', '.join(LOSSES)}")


def image_loss(pred: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The paper's image loss: MSE(speed) + MSE(steer), i.e. the per-target MSEs summed."""
    return ((pred - y) ** 2).mean(dim=0).sum()


def batch_norm_layers(module: torch.nn.Module) -> list[torch.nn.modules.batchnorm._BatchNorm]:
    """The batch-norm layers of `module` that keep running statistics."""
    return [m for m in module.modules()
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm) and m.track_running_stats]


def recompute_batch_norm(module: torch.nn.Module, batches: Iterable[tuple[torch.Tensor, Any]],
                         device: torch.device | None = None) -> int:
    """"Precise BN": replace every batch-norm layer's running mean / variance by the average of its
    batch statistics over `batches` ((x, y) pairs, y unused), the module's weights fixed.

    Training leaves running statistics that are an exponential average (momentum 0.1, i.e. of the last
    ~10 batches) of batch statistics of *augmented* frames taken while the weights still moved, which
    at the paper's batch of 12 is far from what the finished net sees on real frames in eval mode.
    Here the layers are reset and run with `momentum=None` (PyTorch's cumulative average over batches,
    so give batches of one size), batch-norm layers in train mode and everything else in eval mode
    (dropout off), without gradients; momentum and the train/eval mode are restored afterwards.
    Returns the number of frames seen (0, and nothing changed, for a net without batch norm)."""
    bns = batch_norm_layers(module)
    if not bns:
        return 0
    device = device or next(module.parameters()).device
    was_training = module.training
    momenta = [b.momentum for b in bns]
    saved = [(b.running_mean.clone(), b.running_var.clone(), b.num_batches_tracked.clone()) for b in bns]
    n = 0
    try:
        module.eval()
        for b in bns:
            b.reset_running_stats()
            b.momentum = None
            b.train()
        with torch.no_grad():
            for x, *_ in batches:
                module(x.to(device))
                n += len(x)
    finally:
        for b, m in zip(bns, momenta, strict=True):
            b.momentum = m
        module.train(was_training)
    if n == 0:  # no batch: keep what training left rather than the reset (0, 1) statistics
        with torch.no_grad():
            for b, (mean, var, count) in zip(bns, saved, strict=True):
                b.running_mean.copy_(mean)
                b.running_var.copy_(var)
                b.num_batches_tracked.copy_(count)
    return n


def precise_bn_config(p: Any) -> dict[str, Any]:
    """train.vision.precise_bn: absent / None (the defaults), a bool, or {enabled, max_frames,
    batch_size}; the missing keys from PRECISE_BN_DEFAULTS."""
    if p is None:
        p = {}
    elif isinstance(p, bool):
        p = {"enabled": p}
    elif not isinstance(p, Mapping):
        raise ValueError(f"train.vision.precise_bn must be a bool or a mapping, got {p!r}")
    unknown = sorted(set(p) - set(PRECISE_BN_DEFAULTS))
    if unknown:
        raise ValueError(f"train.vision.precise_bn: unknown key(s) {unknown}; "
                         f"known: {list(PRECISE_BN_DEFAULTS)}")
    cfg = {**PRECISE_BN_DEFAULTS, **p}
    cfg = {"enabled": bool(cfg["enabled"]), "max_frames": int(cfg["max_frames"]),
           "batch_size": int(cfg["batch_size"])}
    if cfg["max_frames"] < 2 or cfg["batch_size"] < 2:
        raise ValueError(f"train.vision.precise_bn: max_frames and batch_size must be >= 2, got {cfg}")
    return cfg


def _precise_bn_hook(samples, train_idx: np.ndarray, cfg: Mapping[str, Any], seed: int,
                     device: torch.device):
    """fit's after_epoch for an image net: `recompute_batch_norm` over at most `max_frames` evenly
    spaced training frames (never validation ones), unaugmented, in batches of one size (a shuffle of
    them drawn from (seed, epoch), as ImageBatches does, so that a batch is not a run of near-copies)."""
    from pipeline.dataset.image_data import ImageBatches

    idx = np.asarray(train_idx, dtype=np.int64)
    if len(idx) > cfg["max_frames"]:
        idx = idx[np.linspace(0, len(idx) - 1, cfg["max_frames"]).round().astype(np.int64)]
    bs = min(cfg["batch_size"], len(idx))
    batches = ImageBatches(samples, idx, bs, shuffle=True, seed=seed, augment=None, target_norm=None,
                           drop_last=True)

    def after_epoch(module: torch.nn.Module, epoch: int) -> None:
        recompute_batch_norm(module, batches.epoch(epoch), device)

    return after_epoch


def _optim(p: Mapping[str, Any], seed: int) -> OptimConfig:
    return OptimConfig(lr=float(p["lr"]), decay=float(p["decay"]), eps=float(p.get("adam_eps", 1e-7)),
                       epochs=int(p["epochs"]), patience=p.get("patience"), seed=seed)


def _check_norm_for(norm: Mapping[str, Any], where: Path, drives: Sequence[str]) -> None:
    fitted = norm.get("fitted_on") or {}
    if fitted.get("split") != "train" or sorted(fitted.get("drives") or []) != sorted(set(drives)):
        raise ValueError(f"{where}: statistics fitted on {fitted.get('split')!r} drives "
                         f"{fitted.get('drives')}, but the training windows are of {sorted(set(drives))}; "
                         "normalisation must be fitted on the training drives only (rerun windows@)")


def load_training_windows(windows_dir: Path):
    """(WindowDataset of train.parquet in physical units, norm.json) checked against each other."""
    from pipeline.dataset.windows import WindowDataset

    norm_path = windows_dir / "norm.json"
    norm = load_norm_json(norm_path)
    ds = WindowDataset(windows_dir / "train.parquet")
    if list(norm["inputs"]) != ds.inputs or list(norm["targets"]) != ds.targets:
        raise ValueError(f"{norm_path}: statistics for inputs {list(norm['inputs'])} / targets "
                         f"{list(norm['targets'])}, {windows_dir / 'train.parquet'} holds {ds.inputs} / "
                         f"{ds.targets}")
    _check_norm_for(norm, norm_path, ds.drive.tolist())
    y = ds.Y.numpy()
    if len(y) and (np.abs(y).max() > 1.0 + 1e-6):
        raise ValueError(f"{windows_dir / 'train.parquet'}: targets {ds.targets} reach "
                         f"{float(np.abs(y).max()):.3g}; the controller nets end in tanh and need targets "
                         "in [-1, 1] (throttle, brake in [0, 1], torque in [-1, 1])")
    return ds, norm


def controller_split(ds, val: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Time-block validation windows of the training drives, a gap of `gap_windows` window lengths."""
    rate = float(ds.meta.get("rate_hz") or 50.0)
    window_s = int(ds.meta["timesteps"]) / rate
    # windows overlap while their starts are under one window length apart: a gap of g window lengths
    # between a training and a validation window means starts at least (1 + g) lengths apart
    gap_s = (1.0 + float(val["gap_windows"])) * window_s
    return time_block_split(ds.t0_ns, ds.drive, block_s=float(val["block_s"]),
                            val_every=int(val["val_every"]), gap_s=gap_s)


def dataset_params(c: Mapping[str, Any], dataset: str, net: str | None = None) -> dict[str, Any]:
    """train.controller (or train.vision) with its `by_dataset.<dataset>` overrides merged over it, then
    (given `net`) its `by_net.<net>` ones (a mapping value such as `validation` or `augment` merged key by
    key); `by_dataset` and `by_net` themselves are left out."""
    out = {k: v for k, v in c.items() if k not in ("by_dataset", "by_net")}
    layers = [(c.get("by_dataset") or {}).get(dataset)] + ([(c.get("by_net") or {}).get(net)] if net else [])
    for layer in layers:
        for k, v in (layer or {}).items():
            out[k] = {**out[k], **v} if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def feature_config(features: Mapping[str, Any], X: np.ndarray, norm: Mapping[str, Any]) -> dict[str, Any]:
    """The nets' `features` config from train.controller.features ({lags: [...]}): the lags and the
    scale that gives each causal difference unit variance on the training windows X (physical units)."""
    from pipeline.dataset.norm import mean_std
    from pipeline.models.features import derivative_scale

    lags = [int(v) for v in features.get("lags", [5])]
    mu, sd = mean_std(norm, "inputs")
    return {"lags": lags, "scale": derivative_scale((X - mu) / sd, lags)}


def train_controller(windows_dir: str | Path, out: str | Path, *, dataset: str, net: str, loss: str,
                     params: Mapping[str, Any], live_dir: str | Path | None, checkpoint: str | Path,
                     on_epoch=None, timing_log: str | Path | None = None,
                     shard: Shard | None = None, address: str | None = None) -> FitResult:
    """Train controller `net` with `loss` on `windows_dir`'s train windows; write the model file `out`
    (and the run's wall time to `timing_log`, see _save_trained).

    `params` is params.yaml's `train` group (seed, threads, device, workers, parallel, controller: {...});
    `workers` > 1 trains data-parallel (pipeline.learn.parallel; `address`: the Ray cluster for
    `parallel: ray`); `shard` is set inside such a worker."""
    from pipeline.dataset.sequence_batches import SequenceAugment, SequenceBatches

    windows_dir, c = Path(windows_dir), dataset_params(params["controller"], dataset)
    seed, workers = int(params["seed"]), int(params.get("workers") or 1)
    device = select_device(params.get("device", "auto"))
    if workers > 1 and shard is None:
        from pipeline.learn import parallel as train_parallel

        kwargs = {"windows_dir": windows_dir, "out": out, "dataset": dataset, "net": net, "loss": loss,
                  "params": params, "live_dir": live_dir, "checkpoint": checkpoint, "on_epoch": on_epoch,
                  "timing_log": timing_log}
        launcher = str(params.get("parallel") or "torch")
        print(f"{dataset}/{net}-{loss}: data-parallel on {workers} workers ({launcher})", file=sys.stderr)
        return train_parallel.launch(train_controller, kwargs, workers=workers, launcher=launcher,
                                     device=device, address=address, workdir=Path(checkpoint).parent)
    if shard is not None:
        from pipeline.learn.parallel import worker_threads

        if device.type == "cuda":
            device = torch.device("cuda", torch.cuda.current_device())
        set_determinism(worker_threads(params.get("threads"), shard.world))
    else:
        set_determinism(params.get("threads"))
    ds, norm = load_training_windows(windows_dir)
    train_idx, val_idx = controller_split(ds, c["validation"])
    config = {"n_in": len(ds.inputs), "n_out": len(ds.targets), **(c.get("net", {}).get(net) or {})}
    if c.get("features"):  # the causal derivatives inside the net, scaled on the training windows
        config["features"] = feature_config(c["features"], ds.X.numpy()[train_idx], norm)
    if (config["n_in"], config["n_out"]) != (len(ds.inputs), len(ds.targets)):
        raise ValueError(f"{windows_dir / 'train.parquet'}: windows of {len(ds.inputs)} inputs {ds.inputs} "
                         f"and {len(ds.targets)} targets {ds.targets}, but train.controller.net.{net} asks "
                         f"for n_in={config['n_in']}, n_out={config['n_out']} (leave them out: they come "
                         "from the windows)")
    torch.manual_seed(seed)
    module = models.build(net, **config)
    X, Y = ds.X.numpy(), ds.Y.numpy()
    aug = SequenceAugment.from_params(c.get("augment"))
    common = {"inputs": ds.inputs, "targets": ds.targets}
    train = SequenceBatches(X, Y, norm, train_idx, batch_size=int(c["batch_size"]), seed=seed,
                            shuffle=True, augment=aug, **common)
    val = SequenceBatches(X, Y, norm, val_idx, batch_size=256, shuffle=False, **common)
    name = f"{net}-{loss}"
    if shard is None or shard.is_main:
        print(f"{dataset}/{name}: {models.count_parameters(module):,} parameters, {len(train_idx):,} "
              f"training and {len(val_idx):,} validation windows (of {len(ds):,}), on {device}"
              f"{f' x {shard.world} workers' if shard else ''}", file=sys.stderr)
    result = fit(module, train_epoch=train.epoch, n_train=len(train), val_batches=lambda: val.epoch(0),
                 loss_fn=loss_function(loss, float(c.get("huber_delta", 1.0))), optim=_optim(c, seed),
                 checkpoint=checkpoint, live_dir=live_dir, device=device, desc=f"{dataset}/{name}",
                 fingerprint=fingerprint(FORMAT_TAG, name, config, dict(c), seed, workers,
                                         windows_dir / "train.parquet", windows_dir / "norm.json"),
                 on_epoch=on_epoch, shard=shard)
    if shard is not None and not shard.is_main:
        return result
    _save_trained(out, module, net, config, params, result, device, dataset=dataset, model=name, loss=loss,
                  kind="controller", inputs=ds.inputs, targets=ds.targets, norm=norm,
                  context_steps=int(ds.meta["timesteps"]),  # run with the window it trained on
                  train_drives=sorted(set(ds.drive)), train_windows=len(train_idx), val_windows=len(val_idx),
                  timing_log=timing_log)
    return result


def _save_trained(out: str | Path, module: torch.nn.Module, net: str, config: Mapping[str, Any],
                  params: Mapping[str, Any], result: FitResult, device: torch.device, *,
                  timing_log: str | Path | None = None, **meta: Any) -> Path:
    """The model file of a trained net: weights, config, the exact `train` params and what `meta` adds
    (dataset, targets, norm statistics, drives), with the training history. The wall time goes to
    `timing_log` (JSON), not into the file: the same commit must give the same model bytes."""
    meta.update({"net": net, "params": _plain(params), "history": result.history,
                 "best_epoch": result.best_epoch, "best_val_loss": result.best_val_loss,
                 "n_parameters": models.count_parameters(module), "device": str(device)})
    path = models.save(out, module.cpu(), name=net, config=config, meta=meta)
    if timing_log is not None:
        from pipeline.core.atomic import write_text_atomic

        log = {"model": str(out), "train_time_s": round(result.train_time_s, 3),
               "epochs_run": result.epochs_run, "resumed_from": result.resumed_from, "device": str(device)}
        write_text_atomic(json.dumps(log, indent=2) + "\n", Path(timing_log))
    return path


def train_image(timeline_root: str | Path, frames_root: str | Path, out: str | Path, *, dataset: str,
                net: str, train_drives: Sequence[str], params: Mapping[str, Any],
                live_dir: str | Path | None, checkpoint: str | Path,
                timing_log: str | Path | None = None,
                validation_out: str | Path | None = None) -> FitResult:
    """Train image net `net` (vision, pilotnet, vision2) on the training drives' frames -> speed and
    steering (the run's wall time to `timing_log`; the best weights' predictions on the validation
    blocks to `validation_out`, see validation_predictions)."""
    from pipeline.dataset.image_data import (
        AugmentConfig,
        ImageBatches,
        image_samples,
        image_stats,
        target_norm,
    )

    v, seed = dataset_params(params["vision"], dataset, net), int(params["seed"])
    set_determinism(params.get("threads"))
    device = select_device(params.get("device", "auto"))
    targets = list(v.get("targets", ["speed_mps", "steer_rad"]))
    config = {"n_out": len(targets), **(v.get("net", {}).get(net) or {})}
    torch.manual_seed(seed)
    module = models.build(net, **config)
    samples = image_samples(timeline_root, frames_root, train_drives, targets,
                            frame_stride=int(v.get("frame_stride", 1)),
                            frame_lag=int(getattr(module, "frame_lag", 0)))
    val = v["validation"]
    train_idx, val_idx = time_block_split(samples.t_ns, samples.drive, block_s=float(val["block_s"]),
                                          val_every=int(val["val_every"]), gap_s=float(val["gap_s"]))
    if len(train_idx) == 0 or len(val_idx) == 0:
        raise ValueError(f"{frames_root}: {len(train_idx)} training / {len(val_idx)} validation frames for "
                         f"{dataset} (drives {list(train_drives)}); too few camera frames to train {net}")
    mean, std = image_stats(samples, seed=seed)  # pixel statistics of the training drives' frames
    tnorm = target_norm(samples.Y[train_idx], targets)
    module.set_image_stats(torch.as_tensor(mean, dtype=torch.float32),
                           torch.as_tensor(std, dtype=torch.float32))
    a = v.get("augment") or {}
    aug = AugmentConfig(**{k: a[k] for k in a if k != "enabled"}) if a and a.get("enabled", True) else None
    has_bn = bool(batch_norm_layers(module))
    bs = int(v["batch_size"])
    # a batch-norm net never trains on a short last batch (one of 1 frame would fail, one of a few
    # gives noisy statistics), when there is more than one batch to train on
    train = ImageBatches(samples, train_idx, bs, shuffle=True, seed=seed, augment=aug, target_norm=tnorm,
                         drop_last=has_bn and len(train_idx) >= bs)
    valb = ImageBatches(samples, val_idx, 64, shuffle=False, seed=seed, augment=None, target_norm=tnorm)
    pbn = precise_bn_config(v.get("precise_bn"))
    after_epoch = None
    if has_bn and pbn["enabled"] and len(train_idx) >= 2:  # batch norm needs 2 frames a batch
        after_epoch = _precise_bn_hook(samples, train_idx, pbn, seed, device)
    print(f"{dataset}/{net}: {models.count_parameters(module):,} parameters, {len(train_idx):,} training "
          f"and {len(val_idx):,} validation frames, on {device}"
          f"{', precise batch norm' if after_epoch else ''}", file=sys.stderr)
    result = fit(module, train_epoch=train.epoch, n_train=train.n_frames, val_batches=lambda: valb.epoch(0),
                 loss_fn=image_loss, optim=_optim(v, seed), checkpoint=checkpoint, live_dir=live_dir,
                 device=device, desc=f"{dataset}/{net}", after_epoch=after_epoch,
                 fingerprint=fingerprint(FORMAT_TAG, IMAGE_FORMAT_TAG, net, config, dict(v), pbn, seed,
                                         sorted(train_drives),
                                         *sorted(Path(timeline_root).glob("drive=*/part.parquet"))))
    if validation_out is not None:
        write_validation_predictions(validation_out, validation_predictions(module, valb, tnorm, device),
                                     {"dataset": dataset, "model": net, "validation": dict(val),
                                      "frame_stride": int(v.get("frame_stride", 1))})
    _save_trained(out, module, net, config, params, result, device, dataset=dataset, model=net, loss="mse",
                  kind="image", targets=targets, norm=tnorm, image_mean=[float(m) for m in mean],
                  image_std=[float(s) for s in std], train_drives=sorted(train_drives),
                  train_frames=len(train_idx), val_frames=len(val_idx), timing_log=timing_log)
    return result


VALIDATION_META_KEY = "n2c.validation"


def validation_predictions(module: torch.nn.Module, batches, tnorm: Mapping[str, Any],
                           device: torch.device):
    """The image net's predictions on its validation frames (an unshuffled, unaugmented ImageBatches),
    in physical units: drive, t_ns, frame, per target the recorded value, `<target>_pred` and
    `<target>_train_mean` (the mean predictor: the training frames' mean, `tnorm`'s)."""
    import polars as pl

    from pipeline.dataset.norm import invert_norm, mean_std

    s, idx, names = batches.samples, batches.indices, list(batches.samples.targets)
    module.eval()
    with torch.no_grad():
        pred = np.concatenate([module(x.to(device)).cpu().numpy() for x, _ in batches.epoch(0)]
                              or [np.zeros((0, len(names)), np.float32)])
    pred = invert_norm(pred.astype(np.float32), tnorm, "targets")
    mu, _ = mean_std(tnorm, "targets")
    cols: dict[str, Any] = {"drive": s.drive[idx], "t_ns": s.t_ns[idx], "frame": s.frame[idx]}
    for j, t in enumerate(names):
        cols[t] = s.Y[idx, j].astype(np.float64)
        cols[f"{t}_pred"] = pred[:, j].astype(np.float64)
        cols[f"{t}_train_mean"] = np.full(len(idx), float(mu[j]))
    return pl.DataFrame(cols)


def write_validation_predictions(path: str | Path, df, meta: Mapping[str, Any]) -> Path:
    """Write validation_predictions' table as Parquet atomically, `meta` in the schema metadata."""
    from pipeline.core.atomic import write_table_atomic

    table = df.to_arrow()
    table = table.replace_schema_metadata({VALIDATION_META_KEY: json.dumps(_plain(meta), sort_keys=True)})
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return write_table_atomic(table, path)


def make_baselines(windows_dir: str | Path, out_dir: str | Path, *, dataset: str,
                   image: Mapping[str, Any] | None = None,
                   validation: Mapping[str, Any] | None = None) -> list[Path]:
    """The zero and mean predictors as model files: `zero`, `mean` for the controllers (mean of the
    training targets), the ridge regressions `ridge_raw`, `ridge_physics` (fit_ridge_baselines; their
    penalty chosen on the time-block `validation` windows of train.controller.validation) and, with
    `image` = {timeline_root, frames_root, train_drives, targets}, `image_zero`, `image_mean` for speed
    and steering (these output standardised targets, as the image nets do)."""
    windows_dir, out_dir = Path(windows_dir), Path(out_dir)
    ds, norm = load_training_windows(windows_dir)
    base = {"dataset": dataset, "kind": "controller", "inputs": ds.inputs, "targets": ds.targets,
            "norm": norm, "train_drives": sorted(set(ds.drive)), "n_parameters": 0, "train_time_s": 0.0}
    mean = [float(norm["targets"][t]["mean"]) for t in ds.targets]  # fitted on the training windows
    written = []
    for name, value in (("zero", [0.0] * len(ds.targets)), ("mean", mean)):
        cfg = {"n_out": len(ds.targets), "value": value, "kind": "sequence"}
        written.append(models.save(out_dir / f"{name}.pt", models.build(name, **cfg), name=name, config=cfg,
                                   meta={**base, "model": name, "net": name}))
    written += fit_ridge_baselines(ds, norm, out_dir, base, validation or {})
    if image is not None:
        from pipeline.dataset.image_data import image_samples, target_norm

        targets = list(image["targets"])
        samples = image_samples(image["timeline_root"], image["frames_root"], image["train_drives"], targets)
        tnorm = target_norm(samples.Y, targets)
        mu = np.array([tnorm["targets"][t]["mean"] for t in targets])
        sd = np.array([tnorm["targets"][t]["std"] for t in targets])
        zero_std = (-mu / np.where(sd > 0, sd, 1.0)).tolist()  # physical 0 in standardised units
        ibase = {"dataset": dataset, "kind": "image", "targets": targets, "norm": tnorm,
                 "train_drives": sorted(image["train_drives"]), "n_parameters": 0, "train_time_s": 0.0}
        for name, net, value in (("image_zero", "zero", zero_std),
                                 ("image_mean", "mean", [0.0] * len(targets))):
            cfg = {"n_out": len(targets), "value": value, "kind": "image"}
            written.append(models.save(out_dir / f"{name}.pt", models.build(net, **cfg), name=net, config=cfg,
                                       meta={**ibase, "model": name, "net": net}))
    return written


RIDGE_BASELINES = {"ridge_raw": {"features": "raw"}, "ridge_physics": {"features": "physics"}}


def fit_ridge_baselines(ds, norm: Mapping[str, Any], out_dir: Path, base: Mapping[str, Any],
                        validation: Mapping[str, Any]) -> list[Path]:
    """`ridge_raw` (the whole training window of every input, flat) and `ridge_physics` (levels, their
    causal differences over 5 steps: acceleration and steering rate, speed squared) as model files,
    fitted in closed form on the training windows (pipeline.models.ridge.fit_ridge)."""
    from pipeline.dataset.norm import mean_std
    from pipeline.models.ridge import fit_ridge

    mu, sd = mean_std(norm, "inputs")
    X = ((ds.X.numpy() - mu) / sd).astype(np.float32)
    Y = ds.Y.numpy()
    if validation:
        train_idx, val_idx = controller_split(ds, validation)
    else:
        train_idx, val_idx = np.arange(len(ds)), np.empty(0, np.int64)
    speed = [ds.inputs.index("speed_mps")] if "speed_mps" in ds.inputs else []
    written = []
    for name, extra in RIDGE_BASELINES.items():
        cfg = {"n_in": len(ds.inputs), "n_out": len(ds.targets), "length": int(ds.meta["timesteps"]),
               "squares": speed, **extra}
        module = models.build("ridge", **cfg)
        fitted = fit_ridge(module, X, Y, train_idx, val_idx)
        written.append(models.save(out_dir / f"{name}.pt", module, name="ridge", config=cfg,
                                   meta={**base, "model": name, "net": "ridge", "ridge": fitted,
                                         "n_parameters": int(module.weight.numel() + module.bias.numel())}))
    return written


def _plain(p: Any) -> Any:
    """params as plain JSON-able data (for the model file's meta)."""
    if isinstance(p, Mapping):
        return {str(k): _plain(v) for k, v in p.items()}
    if isinstance(p, (list, tuple)):
        return [_plain(v) for v in p]
    return p
