"""The training loop every n2c model uses: Adam with Keras' time-based decay, per-epoch validation,
early stopping on the best validation loss, an atomic checkpoint per epoch, training curves in dvclive's
layout (pipeline.learn.curves), a progress bar.

Resuming: a killed run leaves `<checkpoint>` (the last finished epoch: weights, Adam state, iteration
count, best weights so far, history). `fit` started again with the same `fingerprint` (a hash of the
data, the params and the code's format) continues from it and ends with the weights an uninterrupted
run gives, because every random draw of an epoch (shuffle, augmentation, dropout) is seeded by
(seed, epoch) alone. A checkpoint with another fingerprint is ignored (and overwritten).

The batches come from callables (`train_epoch(epoch)`, `val_batches()`), so the loop knows nothing of
windows or frames: see `pipeline.learn.jobs` for the controllers and the image models.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from pipeline.core.atomic import write_atomic
from pipeline.learn.parallel import Shard

CHECKPOINT_FORMAT = "n2c-checkpoint"
CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class OptimConfig:
    """Adam as the paper's Keras set-up: lr / (1 + decay * iteration) per batch, Keras' epsilon."""

    lr: float = 0.008
    decay: float = 1e-4
    eps: float = 1e-7
    epochs: int = 500
    patience: int | None = None  # epochs without a better validation loss before stopping (None: never)
    seed: int = 0

    def lr_at(self, iteration: int) -> float:
        """Keras' time-based decay (Keras 2 `decay` argument): lr0 / (1 + decay * iterations)."""
        return self.lr / (1.0 + self.decay * iteration)


@dataclass
class FitResult:
    """What a finished `fit` returns (the module holds the best weights when it returns)."""

    history: list[dict[str, float]]
    best_epoch: int
    best_val_loss: float
    epochs_run: int
    stopped_early: bool
    resumed_from: int | None
    train_time_s: float
    extra: dict[str, Any] = field(default_factory=dict)


def select_device(name: str | None = "auto") -> torch.device:
    """'auto' (or None): CUDA when present, else CPU; 'cpu' / 'cuda' / 'cuda:1' as given."""
    if name in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"train.device is {name!r} but no CUDA device is available")
    return dev


def set_determinism(threads: int | None) -> None:
    """Bit-identical CPU training for a commit: deterministic kernels, a fixed thread count (params).

    The eager switch is set directly: torch.use_deterministic_algorithms also imports torch._inductor,
    seconds in every stage process, only to set the flag of torch.compile, which n2c never uses."""
    setter = getattr(torch._C, "_set_deterministic_algorithms", None)
    if setter is None or "torch._inductor" in sys.modules:  # another torch, or inductor loaded: public way
        torch.use_deterministic_algorithms(True, warn_only=False)
    else:
        setter(True, warn_only=False)
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # what deterministic cuBLAS needs
    if threads:
        torch.set_num_threads(int(threads))


def epoch_seed(seed: int, epoch: int, rank: int = 0) -> int:
    """The torch seed of one epoch (dropout): a pure function of (seed, epoch), so a resume replays it;
    data-parallel workers after the first draw their own masks (rank)."""
    key = f"{seed}:{epoch}" if rank == 0 else f"{seed}:{epoch}:{rank}"
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:7], "little")


def fingerprint(*parts: Any) -> str:
    """sha256 over JSON-able parts and files (Path): what a checkpoint must match to be resumed."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, Path):
            with open(p, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"\0")
    return h.hexdigest()


def _save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    write_atomic(path, lambda tmp: torch.save(state, tmp))


def _load_checkpoint(path: Path, want: str, log: Callable[[str], None]) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a checkpoint we cannot read is not worth a failed run: start over
        log(f"{path}: unreadable checkpoint ({type(exc).__name__}: {exc}); training from the start")
        return None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        log(f"{path}: not an n2c checkpoint; training from the start")
        return None
    if ck.get("fingerprint") != want:
        log(f"{path}: checkpoint of other data or params; training from the start")
        return None
    return ck


class _Progress:
    """A tqdm bar per epoch on stderr (loss, windows/s), quiet when N2C_PROGRESS=0."""

    def __init__(self, total: int, desc: str) -> None:
        self.bar = None
        if os.environ.get("N2C_PROGRESS", "1") != "0":
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, unit="win", file=sys.stderr, leave=False,
                            mininterval=0.5, dynamic_ncols=True)

    def update(self, n: int, loss: float, rate: float) -> None:
        if self.bar is not None:
            self.bar.set_postfix(loss=f"{loss:.4g}", win_s=f"{rate:,.0f}", refresh=False)
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _forward(module: torch.nn.Module, x: torch.Tensor) -> torch.Tensor:
    out = module(x)
    return out[0] if isinstance(out, tuple) else out  # sequence nets return (y, state)


def _step_loss(module: torch.nn.Module, x: torch.Tensor, y: torch.Tensor,
               loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], weight: float) -> torch.Tensor:
    """Forward and backward of one (share of a) batch, the gradient scaled by `weight`; the mean loss."""
    loss = loss_fn(_forward(module, x), y)
    (loss if weight == 1.0 else loss * weight).backward()
    return loss.detach()


def evaluate(module: torch.nn.Module, batches: Iterable[tuple[torch.Tensor, torch.Tensor]],
             loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], device: torch.device,
             shard: Shard | None = None) -> float:
    """Mean loss over batches, weighted by batch size, in eval mode without gradients (with `shard`,
    each data-parallel worker takes every world-th batch and the sums are added up)."""
    module.eval()
    total, n = 0.0, 0
    with torch.no_grad():
        for i, (x, y) in enumerate(batches):
            if shard is not None and i % shard.world != shard.rank:
                continue
            x, y = x.to(device), y.to(device)
            total += float(loss_fn(_forward(module, x), y)) * len(x)
            n += len(x)
    if shard is not None:
        total, n = shard.all_sum([total, n])
    return total / n if n else math.nan


def fit(
    module: torch.nn.Module,
    *,
    train_epoch: Callable[[int], Iterable[tuple[torch.Tensor, torch.Tensor]]],
    n_train: int,
    val_batches: Callable[[], Iterable[tuple[torch.Tensor, torch.Tensor]]],
    loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    optim: OptimConfig,
    checkpoint: str | Path,
    fingerprint: str,
    live_dir: str | Path | None = None,
    device: torch.device | None = None,
    desc: str = "train",
    log: Callable[[str], None] | None = None,
    on_epoch: Callable[[int], None] | None = None,
    after_epoch: Callable[[torch.nn.Module, int], None] | None = None,
    shard: Shard | None = None,
) -> FitResult:
    """Train `module` for `optim.epochs` epochs (or until `optim.patience` epochs bring no better
    validation loss), keep the best-validation weights in `module`, log the curves to `live_dir`.

    `after_epoch(module, epoch)`, when given, runs after an epoch's last optimiser step and before its
    validation (e.g. recomputing batch-norm statistics); what it leaves in `module` is validated, kept
    as the best weights and checkpointed, so it must be deterministic given the weights and `epoch` for
    a resumed run to end as an uninterrupted one. `on_epoch(epoch)` runs after the checkpoint.

    The checkpoint is written after every epoch (atomically) and removed once training has finished.

    With `shard` (pipeline.learn.parallel), this is one of several data-parallel workers: each batch is
    split among them, the gradients summed (every worker takes the same step), and only rank 0 logs,
    checkpoints and shows progress."""
    main = shard is None or shard.is_main
    log = (log or (lambda m: print(m, file=sys.stderr))) if main else (lambda m: None)
    device = device or torch.device("cpu")
    module.to(device)
    ckpt_path = Path(checkpoint)
    opt = torch.optim.Adam(module.parameters(), lr=optim.lr, eps=optim.eps)
    history: list[dict[str, float]] = []
    start, iteration, best_val, best_epoch, bad = 0, 0, math.inf, -1, 0
    best_state: dict[str, torch.Tensor] | None = None
    resumed = None
    ck = _load_checkpoint(ckpt_path, fingerprint, log)
    if ck is not None:
        module.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        start, iteration = int(ck["epoch"]) + 1, int(ck["iteration"])
        best_val, best_epoch, bad = float(ck["best_val"]), int(ck["best_epoch"]), int(ck["bad_epochs"])
        best_state, history = ck["best_model"], list(ck["history"])
        resumed = start
        log(f"{desc}: resuming after epoch {start} from {ckpt_path}")
    live = _open_live(live_dir, history) if main else None
    elapsed = float(ck.get("elapsed_s", 0.0)) if ck is not None else 0.0
    stopped = False
    epoch = start - 1
    trained = 0  # windows trained on in this run (all workers), for throughput figures
    for epoch in range(start, optim.epochs):
        if optim.patience is not None and bad >= optim.patience:
            stopped = True
            break
        t0 = time.perf_counter()
        torch.manual_seed(epoch_seed(optim.seed, epoch, shard.rank if shard else 0))
        module.train()
        bar = _Progress(n_train if main else 0, f"{desc} epoch {epoch + 1}/{optim.epochs}")
        total, seen = 0.0, 0
        for x, y in train_epoch(epoch):
            for g in opt.param_groups:
                g["lr"] = optim.lr_at(iteration)
            opt.zero_grad(set_to_none=True)
            if shard is None:
                x, y = x.to(device, non_blocking=True), y.to(device, non_blocking=True)
                loss = float(_step_loss(module, x, y, loss_fn, 1.0))
                n = len(x)
            else:  # this worker's share, weighted so that the summed gradient is the whole batch's
                part = shard.part(len(x))
                xs, ys = x[part].to(device, non_blocking=True), y[part].to(device, non_blocking=True)
                share = len(xs) / len(x)
                mine = float(_step_loss(module, xs, ys, loss_fn, share)) if len(xs) else 0.0
                loss_sum, n = shard.reduce_step(module, mine * len(xs), len(xs))
                loss = loss_sum / n
            if not math.isfinite(loss):
                raise FloatingPointError(f"{desc}: loss became {loss} in epoch {epoch + 1} "
                                         f"(iteration {iteration}); lower train lr?")
            opt.step()
            iteration += 1
            total += loss * n
            seen += n
            bar.update(n, total / seen, seen / max(time.perf_counter() - t0, 1e-9))
        bar.close()
        train_loss = total / seen if seen else math.nan
        trained += seen
        if after_epoch is not None:
            after_epoch(module, epoch)
        val_loss = evaluate(module, val_batches(), loss_fn, device, shard)
        dt = time.perf_counter() - t0
        elapsed += dt
        row = {"epoch": epoch + 1, "loss": train_loss, "val_loss": val_loss,
               "lr": optim.lr_at(iteration)}
        history.append(row)
        improved = val_loss < best_val
        if improved:
            best_val, best_epoch, bad = val_loss, epoch, 0
            best_state = {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}
        else:
            bad += 1
        log(f"{desc} epoch {epoch + 1}/{optim.epochs}: loss {train_loss:.5g}, val_loss {val_loss:.5g}"
            f"{' (best)' if improved else ''}, {seen / dt:,.0f} windows/s")
        if live is not None:
            live.log(row)
        if main:
            _save_checkpoint(ckpt_path, {
                "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "fingerprint": fingerprint,
                "epoch": epoch, "iteration": iteration, "model": module.state_dict(),
                "optimizer": opt.state_dict(), "best_val": best_val, "best_epoch": best_epoch,
                "bad_epochs": bad, "best_model": best_state, "history": history, "elapsed_s": elapsed})
        if on_epoch is not None and main:
            on_epoch(epoch)
    if best_state is None:
        raise ValueError(f"{desc}: no epoch was trained (train.epochs = {optim.epochs})")
    module.load_state_dict(best_state)
    if live is not None:
        live.end(best_val_loss=best_val, best_epoch=best_epoch + 1, epochs_run=len(history))
    if main:
        ckpt_path.unlink(missing_ok=True)
    return FitResult(history=history, best_epoch=best_epoch + 1, best_val_loss=best_val,
                     epochs_run=len(history), stopped_early=stopped, resumed_from=resumed,
                     train_time_s=elapsed, extra={"windows_trained": trained})


def _open_live(live_dir: str | Path | None, history: list[Mapping[str, float]]):
    """A fresh curve log (pipeline.learn.curves: dvclive's files), with a resumed run's history replayed
    so the curves are whole."""
    if live_dir is None:
        return None
    from pipeline.learn.curves import CurveLog

    live = CurveLog(live_dir)
    for row in history:
        live.log(row)
    return live
