"""Controller run time on CPU: N2CController.step latency for LSTM-5 at its default size (p50 and p99 over
10,000 steps, one intra-op thread; target p99 <= 1 ms, a 1 kHz control loop), and batched prediction
(`run_sequence`) in windows/s over [256, 50, 2] windows for each controller net.

`python -m bench.controller_bench [--steps 10000] [--batch 256] [--repeat 5]`
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

TARGET_P99_MS = 1.0
INPUTS, TARGETS = ["speed_mps", "steer_rad"], ["throttle", "brake", "torque"]
NORM = {"inputs": {"speed_mps": {"mean": 10.0, "std": 3.0}, "steer_rad": {"mean": 0.0, "std": 0.2}},
        "targets": {t: {"mean": 0.0, "std": 1.0} for t in TARGETS}}
META = {"norm": NORM, "inputs": INPUTS, "targets": TARGETS}


def _inputs(shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    """Physical-unit inputs: speed 0-25 m/s, steering wheel angle ~ N(0, 0.3) rad."""
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0.0, 25.0, shape), rng.normal(0.0, 0.3, shape)], axis=-1)


def step_latency(steps: int, warmup: int = 500) -> dict:
    """p50/p99/max of one N2CController.step (LSTM-5, defaults, saved and loaded as a model file), ms."""
    from pipeline.control import N2CController
    from pipeline.models import build, save

    torch.manual_seed(0)
    X = _inputs((warmup + steps,)).tolist()
    with tempfile.TemporaryDirectory() as tmp:
        path = save(Path(tmp) / "lstm5.pt", build("lstm5", n_in=2, n_out=3), name="lstm5",
                    config={"n_in": 2, "n_out": 3}, meta=META)
        ctrl = N2CController(path)
    for v, s in X[:warmup]:
        ctrl.step(v, s)
    ctrl.reset()
    dt = np.empty(steps)
    clock = time.perf_counter_ns
    for i, (v, s) in enumerate(X[warmup:]):
        t0 = clock()
        ctrl.step(v, s)
        dt[i] = clock() - t0
    dt /= 1e6
    return {"steps": steps, "p50_ms": round(float(np.percentile(dt, 50)), 4),
            "p99_ms": round(float(np.percentile(dt, 99)), 4), "max_ms": round(float(dt.max()), 4)}


def batched(net: str, batch: int, repeat: int, timesteps: int = 50) -> float:
    """Windows/s of run_sequence over [batch, timesteps, 2] windows (best of `repeat`)."""
    from pipeline.control import run_sequence
    from pipeline.models import LoadedModel, build

    torch.manual_seed(0)
    model = LoadedModel(build(net, n_in=2, n_out=3).eval(), net, {"n_in": 2, "n_out": 3}, META)
    X = _inputs((batch, timesteps), seed=1).astype(np.float32)
    run_sequence(model, X)  # warm-up
    best = float("inf")
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        run_sequence(model, X)
        best = min(best, time.perf_counter() - t0)
    return batch / best


def main(argv: list[str] | None = None) -> dict:
    from pipeline.models import CONTROLLER_NETS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=10_000, help="timed controller steps")
    ap.add_argument("--batch", type=int, default=256, help="windows per run_sequence call")
    ap.add_argument("--repeat", type=int, default=5, help="batched runs per net; the fastest counts")
    args = ap.parse_args(argv)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        lat = step_latency(args.steps)
    finally:
        torch.set_num_threads(threads)
    ok = lat["p99_ms"] <= TARGET_P99_MS
    print(f"N2CController.step, lstm5 (defaults), CPU, 1 thread, {lat['steps']:,} steps: "
          f"p50 {lat['p50_ms']:.3f} ms  p99 {lat['p99_ms']:.3f} ms  max {lat['max_ms']:.3f} ms  "
          f"(target p99 <= {TARGET_P99_MS} ms: {'ok' if ok else 'MISSED'})")
    out: dict = {"step_lstm5": {**lat, "threads": 1, "target_p99_ms": TARGET_P99_MS, "meets_target": ok},
                 "batched_windows_per_s": {}, "batched_threads": threads, "batch": args.batch}
    print(f"run_sequence, [{args.batch}, 50, 2] windows, CPU, {threads} threads (best of {args.repeat}):")
    for net in CONTROLLER_NETS:
        wps = batched(net, args.batch, args.repeat)
        out["batched_windows_per_s"][net] = round(wps)
        print(f"  {net:10s} {wps:10,.0f} windows/s")
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
