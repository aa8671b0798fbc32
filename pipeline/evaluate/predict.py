"""Predictions as data: every model of a dataset run on its test drives' timelines, one Parquet file per
model and drive (`data/predictions/<dataset>/<model>/drive=<d>/part.parquet`), the evaluation's input.

Warm-up convention (controllers): each run of usable timeline rows (one segment, consecutive grid
steps, finite inputs) is fed to the net causally from the zero state, with the bounded context of its
training window (pipeline.control.n2c_controller: two staggered states, so no output depends on more
than one window of inputs), exactly as `N2CController` drives it live; every row is predicted once.
`t_run_s` (seconds since the run's first row) lets an evaluation leave out the first window's worth of
warm-up if it wants to.
Image models predict every timeline row that carries a camera frame, from that frame alone (the
timeline's 50 Hz rows outnumber a 20 Hz camera's frames, so neighbouring rows share a frame and its
prediction; each frame is run once). A two-frame net (`frame_lag` > 0) sees frame t and t - frame_lag;
a drive's first frames, which have no frame that far back, are paired with its first frame
(`image_data.earlier_frames`).

Columns: t_ns (int64 UTC ns), segment, t_run_s (controllers) or frame (image models), each target as
recorded and `<target>_pred`, in the timeline's units (throttle, brake [0, 1], torque [-1, 1]; speed_mps
m/s, steer_rad rad). The schema metadata 'n2c.predictions' names the model, its file's sha256 and the
timeline it read.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

PREDICTIONS_META_KEY = "n2c.predictions"


def _timeline_columns(timeline: pl.DataFrame, names, where: str) -> None:
    missing = [c for c in names if c not in timeline.columns]
    if missing:
        raise ValueError(f"{where}: timeline lacks {missing}, which the model needs")


def run_controller(model, timeline: pl.DataFrame, *, where: str = "timeline",
                   inputs: np.ndarray | None = None,
                   context: int | str | None = "model") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, t_run_s, predictions) of one causal run per usable stretch of `timeline`, with the bounded
    `context` of pipeline.control.n2c_controller.run_sequence (the model's training window by default).

    `inputs` [rows, n_in] or a batch [B, rows, n_in] (physical units, the model's input order) replaces
    the recorded inputs on the same rows and runs: the noise study and the unified framework feed the
    net other inputs this way. Predictions are [n, n_out] (or [B, n, n_out]) for the returned rows."""
    from pipeline.control.n2c_controller import run_sequence
    from pipeline.timeline.runs import usable_runs

    names = list(model.meta["inputs"])
    _timeline_columns(timeline, names, where)
    starts, lengths = usable_runs(timeline, names)
    X = timeline.select(pl.col(c).cast(pl.Float32) for c in names).to_numpy()
    if inputs is not None:
        if inputs.shape[-2:] != X.shape:
            raise ValueError(f"{where}: inputs of shape {inputs.shape}, the timeline gives {X.shape}")
        X = np.asarray(inputs, dtype=np.float32)
    rows = np.concatenate([np.arange(s, s + n) for s, n in zip(starts, lengths, strict=True)]
                          or [np.empty(0, np.int64)])
    pred = np.empty((*X.shape[:-2], len(rows), len(model.meta["targets"])), np.float32)
    pos = 0
    for s, n in zip(starts.tolist(), lengths.tolist(), strict=True):  # a handful of runs per drive
        pred[..., pos:pos + n, :] = run_sequence(model, X[..., s:s + n, :], context=context)
        pos += n
    t = timeline["t_ns"].to_numpy()
    t_run = np.concatenate([(t[s:s + n] - t[s]) / 1e9 for s, n in zip(starts, lengths, strict=True)]
                           or [np.empty(0)])
    return rows, t_run, pred


def controller_frame(timeline: pl.DataFrame, rows: np.ndarray, t_run: np.ndarray, pred: np.ndarray,
                     targets) -> pl.DataFrame:
    """The predictions table of a controller: t_ns, segment, t_run_s, each target and `<target>_pred`."""
    t = timeline["t_ns"].to_numpy()
    out = {"t_ns": pl.Series("t_ns", t[rows], pl.Int64),
           "segment": pl.Series("segment", timeline["segment"].to_numpy()[rows], pl.Int32),
           "t_run_s": pl.Series("t_run_s", t_run, pl.Float64)}
    for j, name in enumerate(targets):
        recorded = timeline[name].cast(pl.Float64).to_numpy()[rows] if name in timeline.columns else None
        out[name] = pl.Series(name, recorded if recorded is not None else np.full(len(rows), np.nan))
        out[f"{name}_pred"] = pl.Series(f"{name}_pred", pred[:, j].astype(np.float64))
    return pl.DataFrame(out)


def predict_controller(model, timeline: pl.DataFrame, *, where: str = "timeline",
                       inputs: np.ndarray | None = None, context: int | str | None = "model") -> pl.DataFrame:
    """One causal run per usable stretch of `timeline` -> t_ns, segment, t_run_s, targets, *_pred
    (`inputs`, `context`: see run_controller)."""
    rows, t_run, pred = run_controller(model, timeline, where=where, inputs=inputs, context=context)
    return controller_frame(timeline, rows, t_run, pred, list(model.meta["targets"]))


def predict_image(model, timeline: pl.DataFrame, shards, *, batch: int = 256,
                  where: str = "timeline") -> pl.DataFrame:
    """Every timeline row with a stored camera frame -> t_ns, segment, frame, targets, *_pred."""
    import torch

    from pipeline.dataset.image_data import frames_input
    from pipeline.dataset.norm import invert_norm

    targets = list(model.meta["targets"])
    _timeline_columns(timeline, ["frame", *targets], where)
    module = model.module
    lag = int(getattr(module, "frame_lag", 0))
    have = timeline.filter(pl.col("frame").is_not_null() & pl.col("frame").is_in(shards.frames.tolist()))
    frames, row_of = np.unique(have["frame"].to_numpy(), return_inverse=True)  # rows share frames
    pred = np.empty((len(frames), len(targets)), np.float32)
    with torch.no_grad():
        for s in range(0, len(frames), batch):
            x = frames_input(shards, frames[s:s + batch], lag)
            pred[s:s + batch] = module(x).numpy()
    pred = invert_norm(pred, model.meta["norm"], "targets")[row_of]  # each frame run once
    out = {"t_ns": have["t_ns"].cast(pl.Int64), "segment": have["segment"].cast(pl.Int32),
           "frame": have["frame"].cast(pl.Int64)}
    for j, name in enumerate(targets):
        out[name] = have[name].cast(pl.Float64)
        out[f"{name}_pred"] = pl.Series(f"{name}_pred", pred[:, j].astype(np.float64))
    return pl.DataFrame(out)


def file_sha256(path: str | Path) -> str:
    """sha256 of a file (recorded with each prediction, so a metric names the exact weights)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_predictions(df: pl.DataFrame, path: str | Path, meta: Mapping[str, Any]) -> Path:
    """Write one predictions file atomically, with its provenance in the schema metadata."""
    from pipeline.core.atomic import write_table_atomic

    table = df.to_arrow()
    table = table.replace_schema_metadata({PREDICTIONS_META_KEY: json.dumps(dict(meta), sort_keys=True)})
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return write_table_atomic(table, path)


def predict_dataset(models_dir: str | Path, timeline_root: str | Path, frames_root: str | Path,
                    out_root: str | Path, *, test_drives: list[str],
                    threads: int | None = None) -> list[dict[str, Any]]:
    """Every model file of models_dir (`<model>.pt` and `baselines/<model>.pt`; not the tracking N2C's,
    which needs the desired future a closed loop gives) on every test drive ->
    out_root/<model>/drive=<d>/part.parquet. Returns one row per (model, drive) with the row count."""
    import torch

    from pipeline.models import load
    from pipeline.video.frame_store import open_frame_shards

    if threads:
        torch.set_num_threads(int(threads))
    models_dir, timeline_root, out_root = Path(models_dir), Path(timeline_root), Path(out_root)
    paths = sorted(models_dir.glob("*.pt")) + sorted(models_dir.glob("baselines/*.pt"))
    if not paths:
        raise FileNotFoundError(f"{models_dir}: no model files (*.pt); run the train stages first")
    timelines = {}
    for d in sorted(test_drives):
        p = timeline_root / f"drive={d}" / "part.parquet"
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no timeline for test drive {d}")
        timelines[d] = (p, pl.read_parquet(p))
    shards: dict[str, Any] = {}
    summary = []
    for mp in paths:
        model = load(mp)
        sha = file_sha256(mp)
        kind = model.meta.get("kind", "controller")
        if kind == "tracking":  # the tracking N2C needs a desired future: it only drives (closed_loop@)
            continue
        for d, (tp, tl) in timelines.items():
            if kind == "image":
                if d not in shards:
                    shards[d] = open_frame_shards(Path(frames_root) / f"drive={d}")
                df = predict_image(model, tl, shards[d], where=str(tp))
            else:
                df = predict_controller(model, tl, where=str(tp))
            write_predictions(df, out_root / mp.stem / f"drive={d}" / "part.parquet",
                              {"model": mp.stem, "model_file": str(mp), "model_sha256": sha,
                               "timeline": str(tp), "kind": kind, "targets": model.meta["targets"]})
            summary.append({"model": mp.stem, "drive": d, "rows": df.height})
    return summary
