"""DVC stage `train@<dataset>-<net>-<loss>`: a controller net (lstm5, conv_lstm, conv) on the dataset's
training windows -> models/<dataset>/<net>-<loss>.pt, its dvclive curves in reports/train/.

With a 4th argument `plain` (stage `train_plain@`, the ablation): the same net on the paper's plain inputs,
without the causal differences of train.controller.features -> models/<dataset>/<net>-<loss>-plain.pt.
With `seed=<N>` (stage `train_seed@`, the retrain spread): the same net and inputs from seed N instead of
train.seed -> models/<dataset>/<net>-<loss>-seed<N>.pt."""

import sys

from _params import ROOT, dataset, declared, params

from pipeline.learn.jobs import train_controller

spec, net, loss = dataset(sys.argv[1]), sys.argv[2], sys.argv[3]
extra = sys.argv[4:]
plain = extra == ["plain"]
seed = int(extra[0].removeprefix("seed=")) if extra and extra[0].startswith("seed=") else None
if extra and not plain and seed is None:
    raise ValueError(f"stages/train.py: unknown 4th argument {extra}; expected `plain` or `seed=<N>`")
name = f"{net}-{loss}" + ("-plain" if plain else "") + (f"-seed{seed}" if seed is not None else "")
# train_plain declares no train.controller.features: the net gets none (and its file records no such key);
# train_seed declares no train.seed: its seed is the one in its name (and its file records that one)
stage = "train_plain" if plain else "train_seed" if seed is not None else "train"
train = declared(stage, dataset=spec.name, net=net, loss=loss)["train"]
if seed is not None:
    train = {"seed": seed, **train}
r = train_controller(ROOT / "data/windows" / spec.name, ROOT / "models" / spec.name / f"{name}.pt",
                     dataset=spec.name, net=net, loss=loss, params=train,
                     live_dir=ROOT / "reports/train" / spec.name / name,
                     checkpoint=ROOT / "data/checkpoints" / spec.name / f"{name}.ckpt",
                     timing_log=ROOT / "data/logs/train" / spec.name / f"{name}.json",
                     address=params()["engine"].get("address"))  # a Ray cluster for train.parallel: ray
print(f"{spec.name}/{name}: best validation loss {r.best_val_loss:.5g} at epoch {r.best_epoch} of "
      f"{r.epochs_run}, {r.train_time_s:.1f} s", file=sys.stderr)
