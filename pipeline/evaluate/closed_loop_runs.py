"""The closed-loop evaluation of a simulated dataset: `evaluate.closed_loop.run_all` on each test drive's
route with every controller model, the runs written as Parquet (t, pose, speed, commands, pedals) beside
a plot of the driven paths, and the metrics as flat keys `<drive>.<model>.<pair>.<metric>`."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

RUN_COLUMNS = ("t_s", "x_m", "y_m", "yaw_rad", "speed_mps", "steer_rad", "throttle", "brake", "torque",
               "v_cmd_mps", "steer_cmd_rad", "s_m", "cross_track_m", "lane_offset_m")


def _key(run_key: str) -> str:
    """run_all's keys (lstm5.huber.pp_nn, pid.pp_pid, human.reference) -> <model>.<pair>, model as the
    file stem (lstm5-huber), so every row has the same depth."""
    *model, pair = run_key.split(".")
    return f"{'-'.join(model)}.{pair}"


def closed_loop_dataset(sim_root: Path, models_dir: Path, timeline_root: Path, out_dir: Path, *,
                        train_drives: Sequence[str], test_drives: Sequence[str], settings: Mapping[str, Any],
                        tracker_params: Mapping[str, Mapping[str, Any]]) -> dict[str, float]:
    """Metrics of every pair and model on every test drive (numbers only: a completed run has no
    fail_s_m); runs and paths.png under out_dir/<drive>/."""
    from pipeline.core.atomic import write_table_atomic
    from pipeline.evaluate.closed_loop import plot_paths, run_all
    from pipeline.models import load

    models = {p.stem.replace("-", "."): load(p) for p in sorted(models_dir.glob("*-*.pt"))}
    train = [pl.read_parquet(timeline_root / f"drive={d}" / "part.parquet") for d in train_drives]
    metrics: dict[str, float] = {}
    gains = None
    for drive in sorted(test_drives):
        runs = run_all(sim_root / drive, models, train, gains=gains, tracker_params=tracker_params,
                       dt_s=float(settings["dt_s"]), seed=int(settings["seed"]),
                       max_time_s=settings.get("max_time_s"))
        gains = runs.gains  # tuned once, on the training drives
        for k, v in runs.metrics.items():
            if v is not None and not (isinstance(v, float) and math.isnan(v)):
                run_key, metric = k.rsplit(".", 1)
                metrics[f"{drive}.{_key(run_key)}.{metric}"] = float(v)
        for key, res in runs.results.items():
            cols = {c: np.asarray(getattr(res, c), dtype=np.float64) for c in RUN_COLUMNS}
            write_table_atomic(pl.DataFrame(cols).to_arrow(), out_dir / drive / f"{_key(key)}.parquet")
        plot_paths(runs.results, runs.route, out_dir / drive / "paths.png")
    return dict(sorted(metrics.items()))
