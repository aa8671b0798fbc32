"""The evaluation's figures: per-output error bars like the paper's Figs. 8-11, RMSE against input noise,
and predicted against recorded time series; PNGs for reports/README.md and small CSVs for `dvc plots`.
All are drawn from the metric dicts and prediction files, never recomputed."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import polars as pl

from pipeline.core.atomic import write_atomic
from pipeline.report.paper_tables import NETS, PAIRS, PID_PAIRS

OUTPUTS = ("throttle", "brake", "torque")
COLUMN_NAMES = {"human": "human driving", "pp_nn": "PP+NN", "mpc_nn": "MPC+NN", "pp_pid": "PP+PID",
                "mpc_pid": "MPC+PID"}


def _figure(nrows: int = 1, ncols: int = 1, size=(9.0, 3.2)):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, *plt.subplots(nrows, ncols, figsize=size, squeeze=False)


def _save(plt, fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, metadata={"Software": None}))
    plt.close(fig)
    return path


def output_bars(table: Mapping[str, float], metric: str, title: str, path: Path) -> Path | None:
    """One panel per net: bars of each output's error per column (human, pairs), and the PID pairs and
    the mean predictor as reference lines (the paper's Figs. 8-11)."""
    cols = [c for c in ("human", *PAIRS) if any(f"{n}.{c}.{metric}.throttle" in table for n in NETS)]
    nets = [n for n in NETS if f"{n}.human.{metric}.throttle" in table]
    if not nets:
        return None
    plt, fig, axes = _figure(1, len(nets), (3.4 * len(nets), 3.0))
    x = np.arange(len(OUTPUTS))
    width = 0.8 / max(len(cols) + len([p for p in PID_PAIRS if f"pid.{p}.{metric}.throttle" in table]), 1)
    for ax, net in zip(axes[0], nets, strict=True):
        k = 0
        for c in cols:
            vals = [table.get(f"{net}.{c}.{metric}.{o}", np.nan) for o in OUTPUTS]
            ax.bar(x + k * width, vals, width, label=COLUMN_NAMES[c])
            k += 1
        for p in PID_PAIRS:
            if f"pid.{p}.{metric}.throttle" in table:
                ax.bar(x + k * width, [table[f"pid.{p}.{metric}.{o}"] for o in OUTPUTS], width,
                       label=COLUMN_NAMES[p], hatch="//", alpha=0.7)
                k += 1
        for o_i, o in enumerate(OUTPUTS):
            if f"mean.human.{metric}.{o}" in table:
                ax.hlines(table[f"mean.human.{metric}.{o}"], o_i - 0.1, o_i + 0.9, colors="k",
                          linestyles="--", label="mean predictor" if o_i == 0 else None)
        ax.set_xticks(x + width * (k - 1) / 2, OUTPUTS)
        ax.set_title(net)
        ax.set_ylabel(metric.upper())
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    return _save(plt, fig, path)


def noise_curves(noise: Mapping[str, float], path_png: Path, csv_dir: Path) -> Path | None:
    """RMSE (mean over outputs) against the input-noise sigma, one line per dataset, net and loss (and
    one CSV each, `<dataset>.<net>.<loss>.csv` with sigma, rmse, for `dvc plots`)."""
    rows = []
    for k, v in noise.items():
        parts = k.split(".")
        if len(parts) == 6 and parts[4] == "rmse" and parts[5] == "mean" and parts[3].startswith("sigma"):
            sigma = float(parts[3][5:].replace("p", ".").replace("m", "-"))
            rows.append({"model": ".".join(parts[:3]), "sigma": sigma, "rmse": v})
    if not rows:
        return None
    df = pl.DataFrame(rows).sort("model", "sigma")
    csv_dir.mkdir(parents=True, exist_ok=True)
    for (model,), g in df.group_by("model", maintain_order=True):
        write_atomic(csv_dir / f"{model}.csv", lambda tmp, g=g: g.select("sigma", "rmse").write_csv(tmp))
    plt, fig, axes = _figure(1, 1, (6.5, 3.6))
    ax = axes[0][0]
    for model, g in df.group_by("model", maintain_order=True):
        ax.plot(g["sigma"], g["rmse"], marker="o", label=model[0])
    ax.set_xlabel("input noise sigma (standardised units)")
    ax.set_ylabel("RMSE, mean of throttle, brake, torque")
    ax.legend(fontsize=6, ncol=2)
    return _save(plt, fig, path_png)


def prediction_series(pred: pl.DataFrame, targets: Sequence[str], title: str, path_png: Path,
                      csv_dir: Path, name: str) -> Path:
    """Recorded against predicted, one panel per target, over the first test drive (and a CSV per
    target, `<name>.<target>.csv` with t_s, recorded, predicted, for `dvc plots`)."""
    t = ((pred["t_ns"] - pred["t_ns"].min()) / 1e9).alias("t_s")
    df = pred.select(t, *[c for tg in targets for c in (tg, f"{tg}_pred")])
    csv_dir.mkdir(parents=True, exist_ok=True)
    for tg in targets:
        part = df.select("t_s", pl.col(tg).alias("recorded"), pl.col(f"{tg}_pred").alias("predicted"))
        write_atomic(csv_dir / f"{name}.{tg}.csv",
                     lambda tmp, part=part: part.write_csv(tmp, float_precision=5))
    plt, fig, axes = _figure(len(targets), 1, (9.0, 1.9 * len(targets)))
    for ax, tg in zip(axes[:, 0], targets, strict=True):
        ax.plot(df["t_s"], df[tg], lw=0.8, label="recorded")
        ax.plot(df["t_s"], df[f"{tg}_pred"], lw=0.8, label="predicted")
        ax.set_ylabel(tg)
    axes[-1][0].set_xlabel("time (s)")
    axes[0][0].legend(fontsize=7, loc="upper right")
    fig.suptitle(title, fontsize=10)
    return _save(plt, fig, path_png)


def _read_tsv_curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(step, value) of one dvclive metric file (`step<TAB>name` header, one row per epoch)."""
    data = np.loadtxt(path, delimiter="\t", skiprows=1, ndmin=2)
    return data[:, 0], data[:, 1]


def training_curves(train_dir: Path, path_png: Path, title: str) -> Path | None:
    """Loss (dashed) and validation loss (solid) per epoch of every model under `train_dir`
    (reports/train/<dataset>/<model>/plots/metrics/*.tsv, as dvclive writes them); one panel for the
    controllers and one for the image models, whose losses are on other scales."""
    models = sorted(d for d in train_dir.iterdir() if (d / "plots/metrics/val_loss.tsv").is_file()) \
        if train_dir.is_dir() else []
    if not models:
        return None
    image = {"vision", "pilotnet", "vision2"}
    groups = [(t, [m for m in models if (m.name in image) == is_img])
              for t, is_img in (("controllers", False), ("image models", True))]
    groups = [(t, ms) for t, ms in groups if ms]
    plt, fig, axes = _figure(1, len(groups), (5.2 * len(groups), 3.4))
    for ax, (kind, ms) in zip(axes[0], groups, strict=True):
        for i, m in enumerate(ms):
            color = f"C{i % 10}"
            for name, style in (("loss", "--"), ("val_loss", "-")):
                f = m / "plots/metrics" / f"{name}.tsv"
                if f.is_file():
                    step, value = _read_tsv_curve(f)
                    ax.plot(step + 1, value, style, color=color, lw=1.0, marker=".",
                            label=m.name if name == "val_loss" else None)
        ax.set_yscale("log")
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.set_xlabel("epoch")
        ax.set_ylabel("loss (dashed) / validation loss (solid)")
        ax.set_title(kind, fontsize=9)
        ax.legend(fontsize=6, ncol=2)
    fig.suptitle(title, fontsize=10)
    return _save(plt, fig, path_png)
