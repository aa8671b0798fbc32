"""Data-parallel training of the controllers (`train.workers > 1`): the same optimisation as one worker,
its batches split among processes launched by torchrun or Ray Train.

Each worker draws the whole batch of `batch_size` windows as one worker would (the same shuffle and
augmentation, a pure function of (seed, epoch)), keeps its contiguous share, and backpropagates its mean
loss weighted by its share; one all-reduce per step sums the gradients (and the loss), so every worker
takes the same Adam step from the gradient of the whole batch, and the weights stay identical on all of
them. What differs from one worker is the order of floating-point sums and the dropout masks (drawn per
worker): validation losses agree within a tolerance (tests/test_train_parallel.py), not bit for bit.

`launch` runs `fn(**kwargs, shard=Shard(rank, world))` on every worker and returns rank 0's result:
- `torch`: `python -m torch.distributed.run --standalone` on this machine (gloo on CPU, NCCL on GPUs);
- `ray`: a Ray Train `TorchTrainer` on the cluster at `engine.address` / $RAY_ADDRESS, or on a local
  cluster started for the run (the repo and data at the same path on every node, as for `n2c fleet`).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
import traceback
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

LAUNCHERS = ("torch", "ray")


@dataclass(frozen=True)
class Shard:
    """This worker's place among `world` data-parallel workers (the process group is initialised)."""

    rank: int
    world: int

    @property
    def is_main(self) -> bool:
        """Rank 0 writes the checkpoint, the logs and the model file."""
        return self.rank == 0

    def part(self, n: int) -> slice:
        """This worker's contiguous share of a batch of `n` (shares differ by at most one)."""
        return slice(n * self.rank // self.world, n * (self.rank + 1) // self.world)

    def all_sum(self, values: Iterable[float]) -> list[float]:
        """Element-wise sum over the workers (float64)."""
        t = torch.tensor(list(values), dtype=torch.float64, device=_comm_device())
        torch.distributed.all_reduce(t)
        return t.cpu().tolist()

    def reduce_step(self, module: torch.nn.Module, loss_sum: float, n: int) -> tuple[float, int]:
        """Sum every parameter's gradient over the workers in one all-reduce, in place, together with
        the loss sum and window count of the step; returns the whole batch's (loss sum, count).
        A parameter without a gradient (a worker whose share is empty) contributes zeros."""
        params = [p for p in module.parameters() if p.requires_grad]
        for p in params:
            if p.grad is None:
                p.grad = torch.zeros_like(p)
        flat = torch.cat([p.grad.reshape(-1) for p in params]
                         + [torch.tensor([loss_sum, float(n)], dtype=params[0].grad.dtype,
                                         device=params[0].grad.device)])
        torch.distributed.all_reduce(flat)
        offset = 0
        for p in params:
            k = p.numel()
            p.grad.copy_(flat[offset:offset + k].view_as(p.grad))
            offset += k
        return float(flat[offset]), int(round(float(flat[offset + 1])))


def _comm_device() -> torch.device:
    backend = torch.distributed.get_backend()
    return torch.device("cuda", torch.cuda.current_device()) if backend == "nccl" else torch.device("cpu")


def worker_threads(threads: int | None, world: int) -> int | None:
    """Torch CPU threads per worker: the `train.threads` budget shared among the workers of a machine."""
    return None if not threads else max(1, int(threads) // world)


def launch(fn: Callable[..., Any], kwargs: Mapping[str, Any], *, workers: int, launcher: str = "torch",
           device: torch.device | None = None, address: str | None = None,
           workdir: str | Path | None = None) -> Any:
    """Run `fn(**kwargs, shard=...)` on `workers` data-parallel workers; rank 0's return value.

    The job (fn, kwargs) and its result pass through a temporary folder in `workdir`, which every worker
    must see: on a Ray cluster, a folder of the repository on the shared filesystem."""
    if launcher not in LAUNCHERS:
        raise ValueError(f"train.parallel is {launcher!r}; known: {', '.join(LAUNCHERS)}")
    cuda = device is not None and device.type == "cuda"
    if cuda and workers > torch.cuda.device_count():
        raise ValueError(f"train.workers is {workers} on CUDA, but {torch.cuda.device_count()} GPU(s) are "
                         "visible: one worker per GPU (or train.device: cpu)")
    if workdir is not None:
        Path(workdir).mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="n2c-ddp-", dir=workdir) as tmp:
        job = Path(tmp)
        with open(job / "job.pkl", "wb") as fh:
            pickle.dump({"fn": fn, "kwargs": dict(kwargs), "cuda": cuda}, fh)
        if launcher == "torch":
            _run_torchrun(job, workers)
        else:
            _run_ray_train(job, workers, cuda, address)
        err = job / "error.txt"
        if err.exists():
            raise RuntimeError(err.read_text().strip())
        with open(job / "result.pkl", "rb") as fh:
            return pickle.load(fh)


def _run_torchrun(job: Path, workers: int) -> None:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={workers}",
           "--no-python", sys.executable, "-m", "pipeline.learn.parallel", str(job)]
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    proc = subprocess.run(cmd, env=env, stdout=sys.stderr, stderr=sys.stderr)
    if proc.returncode != 0 and not (job / "error.txt").exists():
        (job / "error.txt").write_text(f"train.workers={workers}: torchrun exited with {proc.returncode} "
                                       "(a worker died; its output is above)")


def _run_ray_train(job: Path, workers: int, cuda: bool, address: str | None) -> None:
    from pipeline.scale.engine import ray_session

    with ray_session(workers, address, log_to_driver=True):
        from ray.train import RunConfig, ScalingConfig
        from ray.train.torch import TorchTrainer

        trainer = TorchTrainer(_ray_worker, train_loop_config={"job": str(job)},
                               scaling_config=ScalingConfig(num_workers=workers, use_gpu=cuda),
                               run_config=RunConfig(name="n2c-train", storage_path=str(job / "ray")))
        try:
            trainer.fit()
        except Exception as exc:  # the worker's own error, when it wrote one, says more
            if not (job / "error.txt").exists():
                (job / "error.txt").write_text(f"train.workers={workers} (Ray Train): "
                                               f"{type(exc).__name__}: {exc}")


def _ray_worker(config: Mapping[str, Any]) -> None:
    import ray.train

    ctx = ray.train.get_context()
    _work(Path(config["job"]), ctx.get_world_rank(), ctx.get_world_size(), ctx.get_local_rank(), init=False)


def _work(job: Path, rank: int, world: int, local_rank: int, init: bool) -> None:
    """One worker: the process group (unless the launcher made it), then the job; rank 0 keeps the
    result, and the first error (with the worker's rank) is kept for the parent to raise."""
    with open(job / "job.pkl", "rb") as fh:
        spec = pickle.load(fh)
    if spec["cuda"]:
        torch.cuda.set_device(local_rank)
    if init:
        torch.distributed.init_process_group("nccl" if spec["cuda"] else "gloo")
    try:
        result = spec["fn"](**spec["kwargs"], shard=Shard(rank, world))
    except BaseException as exc:
        err = job / "error.txt"
        if not err.exists():
            err.write_text(f"train worker {rank} of {world}: {type(exc).__name__}: {exc}\n"
                           + "".join(traceback.format_exception(exc)[-3:]))
        raise
    finally:
        if init:
            torch.distributed.destroy_process_group()
    if rank == 0:
        with open(job / "result.pkl.tmp", "wb") as fh:
            pickle.dump(result, fh)
        os.replace(job / "result.pkl.tmp", job / "result.pkl")


if __name__ == "__main__":  # a torchrun worker: RANK, WORLD_SIZE, MASTER_ADDR/PORT come from torchrun
    _work(Path(sys.argv[1]), int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"]),
          int(os.environ["LOCAL_RANK"]), init=True)
