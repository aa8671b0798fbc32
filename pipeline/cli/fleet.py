"""`n2c fleet repro`: the per-drive DVC stages that are out of date, in parallel on an engine (local
processes or a Ray cluster), recorded in dvc.lock, then `dvc repro` for the rest (pipeline.scale.fleet).
`n2c fleet status`: per layer and dataset, which drives a layer stage would recompute and why, from the
layer's `_manifest.json` (pipeline.scale.layer_runner)."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from pipeline.cli.common import EXIT_OK, HELP_FORMAT, CliError, examples

EXIT_FAILED = 1

EXAMPLES = """
examples:
  n2c fleet repro                               # engine, workers, address from params.yaml `engine:`
  n2c fleet repro --engine local --workers 8    # 8 drives at a time on this machine
  n2c fleet repro --engine ray --workers 2      # a local Ray cluster of 2 CPUs, started for the run
  RAY_ADDRESS=ray://head:10001 n2c fleet repro --engine ray   # an existing cluster (shared filesystem)
  n2c fleet repro --drives-only                 # stop after the per-drive stages (no `dvc repro` after)
  n2c fleet plan                                # which per-drive stages exist, in dependency order
  n2c fleet status --layer decoded --dataset kia   # which drives of a layer are stale, and why
"""


def add_subparser(sub, add) -> None:
    """The `fleet` command: `repro` and `plan`."""
    epilog = examples(EXAMPLES)
    p = add("fleet", "the per-drive stages (decode, timeline, camera frames) in parallel on an engine: "
            "local processes or Ray", epilog)
    acts = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    r = acts.add_parser("repro", help="run the stale per-drive stages on the engine, then dvc repro",
                        epilog=epilog, formatter_class=HELP_FORMAT)
    r.add_argument("--engine", choices=("local", "ray"), help="default: params.yaml engine.kind")
    r.add_argument("--workers", type=int, help="tasks at a time (default: params.yaml engine.workers)")
    r.add_argument("--address", help="Ray cluster address (default: engine.address, else $RAY_ADDRESS)")
    r.add_argument("--drives-only", action="store_true", help="do not run `dvc repro` afterwards")
    r.add_argument("--root", type=Path, default=Path("."), help="the repository (default: here)")
    r.set_defaults(func=cmd_repro)
    q = acts.add_parser("plan", help="the per-drive stage instances in dependency order", epilog=epilog,
                        formatter_class=HELP_FORMAT)
    q.add_argument("--root", type=Path, default=Path("."), help="the repository (default: here)")
    q.set_defaults(func=cmd_plan)
    s = acts.add_parser("status", help="the stale drives of each layer and dataset, and why",
                        epilog=epilog, formatter_class=HELP_FORMAT)
    s.add_argument("--layer", choices=("decoded", "timeline", "frames"), help="one layer (default: all)")
    s.add_argument("--dataset", help="one dataset (default: every dataset with a folder in the layer)")
    s.add_argument("--root", type=Path, default=Path("."), help="the repository (default: here)")
    s.set_defaults(func=cmd_status)


def _engine_params(root: Path) -> dict:
    import yaml

    path = root / "params.yaml"
    if not path.is_file():
        raise CliError(f"{path}: no params.yaml (run n2c fleet in the repository root, or pass --root)")
    return (yaml.safe_load(path.read_text(encoding="utf-8")) or {}).get("engine") or {}


def cmd_plan(args: argparse.Namespace) -> int:
    from pipeline.scale.fleet import PER_DRIVE_STAGES, plan

    stages = _engine_params(args.root).get("stages") or PER_DRIVE_STAGES
    upstream, gens = plan(args.root, stages)
    print(f"upstream (run by dvc repro first): {', '.join(upstream) or '-'}")
    for i, gen in enumerate(gens, 1):
        print(f"generation {i}: {len(gen)} stage(s): {', '.join(gen)}")
    return EXIT_OK


def cmd_repro(args: argparse.Namespace) -> int:
    from pipeline.core.fork_pool import resolve_workers
    from pipeline.scale.engine import ENGINES
    from pipeline.scale.fleet import PER_DRIVE_STAGES, fleet_repro

    p = _engine_params(args.root)
    engine = args.engine or p.get("kind", "local")
    if engine not in ENGINES:
        raise CliError(f"params.yaml engine.kind {engine!r}: expected one of {', '.join(ENGINES)}")
    workers = args.workers or resolve_workers(p.get("workers"))
    try:
        run = fleet_repro(args.root, engine=engine, workers=workers,
                          address=args.address or p.get("address"),
                          stages=p.get("stages") or PER_DRIVE_STAGES,
                          log=lambda m: print(m, file=sys.stderr, flush=True))
    except RuntimeError as exc:
        raise CliError(str(exc)) from exc
    print(f"fleet: {len(run.results) - len(run.failed)} succeeded, {len(run.failed)} failed, "
          f"{len(run.skipped)} skipped (upstream failed), {run.up_to_date} up to date", file=sys.stderr)
    if run.failed or run.skipped:
        for r in run.failed:
            print(f"  FAILED {r.name} (exit {r.returncode}): {r.error.splitlines()[-1] if r.error else ''}",
                  file=sys.stderr)
        for s in run.skipped:
            print(f"  skipped {s}", file=sys.stderr)
        print("fix them and rerun `n2c fleet repro`: only these run again", file=sys.stderr)
        return EXIT_FAILED
    if args.drives_only:
        return EXIT_OK
    from pipeline.scale.fleet import dvc_executable

    return subprocess.run([dvc_executable(), "repro"], cwd=args.root).returncode


def _layer_datasets(root: Path, layer: str, dataset: str | None) -> list[str]:
    if dataset:
        return [dataset]
    folder = root / "data" / layer
    return sorted(p.name for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []


def status_lines(root: Path, layer: str, dataset: str) -> list[str]:
    """What `n2c fleet status` prints for one layer and dataset."""
    from pipeline.scale.layer_runner import LAYER_STAGES, layer_inputs, layer_status
    from pipeline.scale.manifest import MANIFEST, read_manifest

    out_dir = root / "data" / layer / dataset
    name = f"{layer}/{dataset}"
    if read_manifest(out_dir) is None:
        return [f"{name}: no manifest ({out_dir / MANIFEST} is not there): this layer is still built by the "
                "per-drive DVC stages, not by a layer stage; `dvc status` says what is stale"]
    found = None
    for stage in LAYER_STAGES[layer]:
        try:
            found = layer_inputs(root, stage, dataset)
        except KeyError:
            continue
        if found:
            break
    if found is None:
        return [f"{name}: no stage of dvc.yaml lists drives of dataset {dataset!r}"]
    recipe, drives = found
    status = layer_status(out_dir, drives, recipe, root=root)
    stale = {d: why for d, why in status.items() if why != "up-to-date"}
    lines = [f"{name}: {len(stale)} of {len(status)} drive(s) stale"]
    lines += [f"  {d}: {why}" for d, why in stale.items()]
    return lines


def cmd_status(args: argparse.Namespace) -> int:
    layers = [args.layer] if args.layer else ["decoded", "timeline", "frames"]
    printed = False
    for layer in layers:
        for ds in _layer_datasets(args.root, layer, args.dataset):
            print("\n".join(status_lines(args.root, layer, ds)))
            printed = True
    if not printed:
        print(f"no layer folder under {args.root / 'data'} for "
              f"{args.layer or 'decoded, timeline, frames'}{' / ' + args.dataset if args.dataset else ''}")
    return EXIT_OK
