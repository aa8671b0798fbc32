"""What the `report` stage writes: reports/metrics/<table>.json (the paper's tables, DVC metrics),
reports/plots/ (PNG figures and the CSVs `dvc plots` draws) and reports/README.md (every table and
figure, readable on GitHub). Each directory is rebuilt aside and swapped in whole, so a failed run keeps
the reports of the last good one."""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import polars as pl

from pipeline.core.atomic import replace_dir_atomic
from pipeline.report.paper_tables import build_tables

README_HEADER = """# n2c results

Every table below is rendered from `reports/metrics/<table>.json` (DVC metrics: `dvc metrics show`,
`dvc metrics diff HEAD~1`, `n2c report diff HEAD~1 HEAD`) by the `report` stage, and every number in
those files is recomputed from the prediction files under `data/predictions/` and `data/evaluation/`
(`pipeline/evaluate/metrics.py`). Units: throttle and brake in [0, 1], steering torque in [-1, 1]; speed
in m/s, steering angle in rad. The paper's numbers, where shown, were measured on the authors' data, not ours.

Profile: **{profile}**. {profile_note}
"""
PROFILE_NOTES = {
    "smoke": "The smoke profile is a pipeline check (minutes of simulated driving, a few epochs): its "
             "numbers show that every stage runs and where the nets stand against the baselines, not "
             "the paper's results.",
}


def _json(path: Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=1, sort_keys=True) + "\n", encoding="utf-8")


def _plots(tables: Mapping[str, Mapping[str, float]], predictions_root: Path,
           series: Sequence[str], out: Path, *, datasets: Sequence[str] = (),
           train_root: Path | None = None) -> None:
    from pipeline.report.figures import noise_curves, output_bars, prediction_series, training_curves

    for ds in datasets if train_root is not None else ():
        training_curves(train_root / ds, out / "figures" / f"training_{ds}.png",
                        f"{ds}: training curves (dvclive, reports/train/{ds}/)")

    for table, loss in (("table1", "MSE"), ("table2", "smooth-L1")):
        if table in tables:
            for metric in ("rmse", "mae"):
                output_bars(tables[table], metric,
                            f"KIA, nets trained with {loss}: {metric.upper()} per output",
                            out / "figures" / f"{table}_{metric}_per_output.png")
    if "noise" in tables:
        noise_curves(tables["noise"], out / "figures" / "noise_rmse.png", out / "noise")
    for ds in datasets:  # every dataset, a user's own too: each series model it has, on each test drive
        for model in series:
            for f in sorted((predictions_root / ds / model).glob("drive=*/part.parquet")):
                pred, drive = pl.read_parquet(f), f.parent.name.removeprefix("drive=")
                targets = [c.removesuffix("_pred") for c in pred.columns if c.endswith("_pred")]
                name = f"{ds}_{model}_{drive}"
                prediction_series(pred, targets, f"{ds} {model}, test drive {drive}: recorded and predicted",
                                  out / "figures" / f"series_{name}.png", out / "series", name)


IMAGE_TARGETS = ("speed_mps", "steer_rad")


def image_validation_table(validation_root: Path, datasets: Sequence[str]) -> dict[str, float]:
    """The image nets on their validation blocks (held-out time blocks of the training drives), from
    train_image@'s `<root>/<dataset>/<model>.parquet`: per target the net's RMSE, the RMSE of the zero
    and of the mean predictor (the training frames' mean, the file's `<target>_train_mean`) on the same
    frames, and the net's over each (`vs_zero`, `vs_mean`): keys `<dataset>.<model>.<column>.<target>`."""
    from pipeline.evaluate.metrics import error_metrics

    def rmse(df: pl.DataFrame, t: str, pred: pl.Expr) -> float:
        return error_metrics(df.select(pl.col(t), pred.cast(pl.Float64).alias(f"{t}_pred")), [t])[t]["rmse"]

    out: dict[str, float] = {}
    for ds in datasets:
        for f in sorted((validation_root / ds).glob("*.parquet")):
            df = pl.read_parquet(f)
            for t in IMAGE_TARGETS:
                net = rmse(df, t, pl.col(f"{t}_pred"))
                out[f"{ds}.{f.stem}.rmse.{t}"] = net
                for name, p in (("zero", pl.lit(0.0)), ("mean", pl.col(f"{t}_train_mean"))):
                    base = rmse(df, t, p)
                    out[f"{ds}.{f.stem}.rmse_{name}.{t}"] = base
                    out[f"{ds}.{f.stem}.vs_{name}.{t}"] = net / base if base > 0 else math.nan
    return out


def build_reports(evaluation_dir: Path, predictions_root: Path, reports_dir: Path, *,
                  datasets: Sequence[str], series: Sequence[str], profile: str,
                  closed_loop_root: Path | None = None, train_root: Path | None = None,
                  extra_tables: Mapping[str, Mapping[str, float]] | None = None,
                  validation_root: Path | None = None) -> dict[str, int]:
    """reports/metrics, reports/plots and reports/README.md from the per-dataset evaluation metrics
    (and, with `validation_root`, the image nets' validation-block predictions: image_validation_table):
    each dataset's own table (results_<dataset>) first, then the paper's; `series`: the models whose
    recorded-vs-predicted series are plotted for every dataset that has them, one figure per test drive.

    Returns {table: number of cells}."""
    from pipeline.report.tables import SPECS, results_spec, write_reports_readme

    per = {}
    for ds in datasets:
        f = evaluation_dir / f"{ds}.json"
        if not f.is_file():
            raise FileNotFoundError(f"{f}: no evaluation metrics for dataset {ds} (run evaluate@{ds})")
        per[ds] = json.loads(f.read_text(encoding="utf-8"))
    tables = build_tables(per) | dict(extra_tables or {})
    if validation_root is not None and (val := image_validation_table(validation_root, datasets)):
        tables["image_validation"] = val
    closed, gains = {}, {}
    for f in sorted(evaluation_dir.glob("closed_loop_*.json")):
        ds = f.stem.removeprefix("closed_loop_")
        for k, v in json.loads(f.read_text(encoding="utf-8")).items():
            if k.startswith("gains."):  # the PID gains tuned in closed loop: their own table
                gains[f"{ds}.{k.removeprefix('gains.')}"] = v
            else:
                closed[f"{ds}.{k}"] = v
    if closed:
        tables["closed_loop"] = closed
    if gains:
        tables["closed_loop_gains"] = gains

    def metrics(tmp: Path) -> None:
        for name, t in tables.items():
            _json(tmp / f"{name}.json", dict(sorted(t.items())))

    replace_dir_atomic(reports_dir / "metrics", metrics)

    def plots(tmp: Path) -> None:
        _plots(tables, predictions_root, series, tmp, datasets=datasets, train_root=train_root)
        for png in sorted(closed_loop_root.glob("*/*/paths.png")) if closed_loop_root else []:
            ds, drive = png.parent.parent.name, png.parent.name
            (tmp / "figures").mkdir(parents=True, exist_ok=True)
            shutil.copyfile(png, tmp / "figures" / f"closed_loop_{ds}_{drive}.png")
            route_png = png.parent / "route.png"  # path over the road, speed vs reference, commands
            if route_png.is_file():
                shutil.copyfile(route_png, tmp / "figures" / f"closed_loop_route_{ds}_{drive}.png")

    replace_dir_atomic(reports_dir / "plots", plots)
    header = README_HEADER.format(profile=profile, profile_note=PROFILE_NOTES.get(profile, ""))
    specs = [*(results_spec(ds) for ds in datasets), *SPECS]
    write_reports_readme(specs, reports_dir / "metrics", reports_dir / "plots", reports_dir / "README.md",
                         header=header)
    return {name: len(t) for name, t in tables.items()}
