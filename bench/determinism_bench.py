"""What each CPU reproducibility switch costs, and whether it changes the trained weights on this machine.

Each configuration trains every controller net (LSTM-5, Conv-LSTM, Conv; the image net VisionNet) for a
few Adam steps on fixed synthetic data in a fresh interpreter, with torch's deterministic algorithms on
and a fixed thread count, and prints the step time and the sha256 of the final weights. Configurations:
none (torch's own choices), ATEN_CPU_CAPABILITY=avx2 (torch's kernels: the AVX2 path on every x86-64 CPU;
AVX-512 kernels round differently), MKL_CBWR=AVX2 (MKL's conditional numerical reproducibility: one code
path on every CPU with AVX2), ONEDNN_MAX_CPU_ISA=AVX2 (oneDNN: no AVX-512/AMX kernels), and all three,
which is what the stages set (stages/_params.py). Same hash as `none` = the switch changes nothing here.

`python -m bench.determinism_bench [--steps 20] [--threads 2]`
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

SWITCHES = {
    "none": {},
    "ATEN_CPU_CAPABILITY=avx2": {"ATEN_CPU_CAPABILITY": "avx2"},
    "MKL_CBWR=AVX2": {"MKL_CBWR": "AVX2"},
    "ONEDNN_MAX_CPU_ISA=AVX2": {"ONEDNN_MAX_CPU_ISA": "AVX2"},
    "all three (the stages)": {"ATEN_CPU_CAPABILITY": "avx2", "MKL_CBWR": "AVX2",
                               "ONEDNN_MAX_CPU_ISA": "AVX2"},
}
NETS = ("lstm5", "conv_lstm", "conv", "vision")
_KEYS = ("ATEN_CPU_CAPABILITY", "MKL_CBWR", "ONEDNN_MAX_CPU_ISA")


def _child(steps: int, threads: int) -> None:
    """Train each net `steps` Adam steps on seeded data; print {net: [sha256, s/step], capability}."""
    import hashlib
    import time

    import torch

    from pipeline import models
    from pipeline.learn.loop import set_determinism

    set_determinism(threads)
    out: dict = {"capability": torch.backends.cpu.get_cpu_capability()}
    for net in NETS:
        torch.manual_seed(0)
        g = torch.Generator().manual_seed(1)
        if net == "vision":
            m = models.build(net, n_out=2)
            x, y = torch.rand(16, 3, 66, 200, generator=g), torch.rand(16, 2, generator=g)
        else:
            m = models.build(net, n_in=2, n_out=3)
            x, y = torch.randn(32, 50, 2, generator=g), torch.rand(32, 50, 3, generator=g)
        opt = torch.optim.Adam(m.parameters(), lr=1e-3)
        m.train()
        t0 = time.perf_counter()
        for _ in range(steps):
            opt.zero_grad(set_to_none=True)
            pred = m(x) if net == "vision" else m(x)[0]
            torch.nn.functional.mse_loss(pred, y).backward()
            opt.step()
        dt = (time.perf_counter() - t0) / steps
        h = hashlib.sha256()
        for t in m.state_dict().values():
            h.update(t.detach().cpu().numpy().tobytes())
        out[net] = [h.hexdigest()[:16], dt]
    print(json.dumps(out))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        _child(args.steps, args.threads)
        return 0
    base_env = {k: v for k, v in os.environ.items() if k not in _KEYS}
    results = {}
    for name, extra in SWITCHES.items():
        proc = subprocess.run([sys.executable, "-m", "bench.determinism_bench", "--child", "--steps",
                               str(args.steps), "--threads", str(args.threads)],
                              env={**base_env, **extra}, capture_output=True, text=True, check=True)
        results[name] = json.loads(proc.stdout.strip().splitlines()[-1])
    ref = results["none"]
    print(f"{args.steps} Adam steps per net, {args.threads} threads, deterministic algorithms on; "
          f"torch picks {ref['capability']} kernels here")
    print(f"{'switch':<28}" + "".join(f"{n:>22}" for n in NETS))
    for name, r in results.items():
        cells = []
        for n in NETS:
            same = "same" if r[n][0] == ref[n][0] else "DIFF"
            cells.append(f"{r[n][1] * 1e3:8.1f} ms ({r[n][1] / ref[n][1]:.2f}x) {same}")
        print(f"{name:<28}" + "".join(f"{c:>22}" for c in cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
