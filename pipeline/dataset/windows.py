"""Fixed-length windows over timelines, train/test splits by drive, their Parquet files and torch loaders.

A window is `length` consecutive grid rows of one drive and one segment, all with finite inputs and
targets. Windows start at run_start + k * stride inside each run of usable rows (a run ends at a
segment change, a drive change, a missing grid step or a row with a null input/target), so no window
ever crosses a gap. Splits are by drive (or scenario pattern), never by random windows, because
overlapping windows from one drive on both sides would leak.

Windows file (`train.parquet` / `test.parquet`), one row per window:
  drive   string    drive id
  segment int32     the timeline segment the window lies in
  t0_ns   int64     UTC epoch ns of the window's first row
  X       Array(Float32, (length, n_inputs))   inputs, physical units (see the timeline's units)
  Y       Array(Float32, (length, n_targets))  targets, throttle/brake [0,1], torque [-1,1]
Schema metadata 'n2c.windows' (JSON): split, inputs, targets, timesteps, windows, drives and the
caller's extras (stride, rate_hz, ...). Values are stored raw; `norm.json` beside them holds the
statistics fitted on the training windows, applied by the loader. Nested fixed-size lists with zstd
were the fastest layout to read back into numpy here (polars decodes them into one contiguous buffer
that numpy and torch view without copying).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.atomic import move_into_place, temp_path
from pipeline.core.startup import lazy_import
from pipeline.dataset.norm import apply_norm, load_norm_json, window_arrays
from pipeline.timeline.channels import DEFAULT_INPUTS, DEFAULT_TARGETS
from pipeline.timeline.resample import encode_metadata, parquet_metadata
from pipeline.timeline.runs import usable_runs

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work

WINDOWS_META_KEY = "n2c.windows"
WINDOW_UNITS = {"drive": "1 (drive id)", "segment": "1 (timeline segment)", "t0_ns": "ns (UTC epoch)",
                "X": "see n2c.windows inputs (timeline units)", "Y": "see n2c.windows targets"}


# ------------------------------------------------------------------------------------------- windows


def make_windows(
    timeline: pl.DataFrame,
    *,
    length: int,
    stride: int,
    inputs: Sequence[str] = DEFAULT_INPUTS,
    targets: Sequence[str] = DEFAULT_TARGETS,
    step_ns: int | None = None,
) -> np.ndarray:
    """Row indices (int64) where windows of `length` rows start, every `stride` rows inside each run.

    A run is a maximal stretch of rows with one segment (and one `drive`, if the column exists),
    consecutive grid times (difference `step_ns`; default: the smallest positive difference) and
    finite inputs and targets. Rows with a null segment are never used.
    """
    if length < 1 or stride < 1:
        raise ValueError(f"length and stride must be >= 1, got {length}, {stride}")
    run_start, run_len = usable_runs(timeline, (*inputs, *targets), step_ns)
    per_run = np.maximum(0, (run_len - length) // stride + 1)
    total = int(per_run.sum())
    first_of_run = np.repeat(np.cumsum(per_run) - per_run, per_run)
    return np.repeat(run_start, per_run) + stride * (np.arange(total, dtype=np.int64) - first_of_run)


def windows_table(
    timeline: pl.DataFrame,
    starts: np.ndarray,
    *,
    drive: str,
    length: int,
    inputs: Sequence[str] = DEFAULT_INPUTS,
    targets: Sequence[str] = DEFAULT_TARGETS,
) -> pl.DataFrame:
    """The windows starting at `starts` (from make_windows) as a table: drive, segment, t0_ns, X, Y."""
    starts = np.asarray(starts, dtype=np.int64)
    if starts.size and (starts.min() < 0 or starts.max() + length > timeline.height):
        raise ValueError(f"window starts out of range for a timeline of {timeline.height} rows")
    rows = starts[:, None] + np.arange(length, dtype=np.int64)
    X = timeline.select(pl.col(c).cast(pl.Float32) for c in inputs).to_numpy()[rows]
    Y = timeline.select(pl.col(c).cast(pl.Float32) for c in targets).to_numpy()[rows]
    X = np.ascontiguousarray(X.reshape(starts.size, length, len(inputs)), dtype=np.float32)
    Y = np.ascontiguousarray(Y.reshape(starts.size, length, len(targets)), dtype=np.float32)
    return pl.DataFrame({
        "drive": pl.repeat(drive, starts.size, dtype=pl.String, eager=True),
        "segment": pl.Series("segment", timeline["segment"].to_numpy()[starts], dtype=pl.Int32),
        "t0_ns": pl.Series("t0_ns", timeline["t_ns"].to_numpy()[starts], dtype=pl.Int64),
        "X": pl.Series("X", X, dtype=pl.Array(pl.Float32, (length, len(inputs)))),
        "Y": pl.Series("Y", Y, dtype=pl.Array(pl.Float32, (length, len(targets)))),
    })


def build_windows(
    timelines: Mapping[str, pl.DataFrame],
    *,
    length: int,
    stride: int,
    inputs: Sequence[str] = DEFAULT_INPUTS,
    targets: Sequence[str] = DEFAULT_TARGETS,
) -> pl.DataFrame:
    """Windows of several drives ({drive: timeline}) in one table, drives in sorted order."""
    parts = []
    for drive in sorted(timelines):
        tl = timelines[drive]
        starts = make_windows(tl, length=length, stride=stride, inputs=inputs, targets=targets)
        parts.append(windows_table(tl, starts, drive=drive, length=length, inputs=inputs, targets=targets))
    if not parts:
        raise ValueError("build_windows needs at least one timeline")
    return pl.concat(parts, how="vertical")


# ------------------------------------------------------------------------------------------ files


def _feature_names(norm: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    return list(norm["inputs"]), list(norm["targets"])


def write_windows(
    train: pl.DataFrame,
    test: pl.DataFrame,
    norm: Mapping[str, Any],
    out_dir: str | Path,
    *,
    meta: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """Write out_dir/train.parquet, test.parquet and norm.json (each atomically, replaced together).

    Refuses drives present in both splits and statistics not fitted on exactly this training table.
    `meta` (e.g. {"stride": 1, "rate_hz": 50}) goes into each file's 'n2c.windows' metadata.
    """
    train_drives = sorted(train["drive"].unique().to_list())
    test_drives = sorted(test["drive"].unique().to_list())
    both = sorted(set(train_drives) & set(test_drives))
    if both:
        raise ValueError(f"drives {both} are in both the train and the test windows")
    fitted = norm.get("fitted_on", {})
    if fitted.get("windows") != train.height or fitted.get("drives") != train_drives:
        raise ValueError(f"normalisation statistics were fitted on {fitted.get('windows')} windows of "
                         f"{fitted.get('drives')}, not on this training split ({train.height} windows of "
                         f"{train_drives})")
    inputs, targets = _feature_names(norm)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    temps: list[tuple[str, Path]] = []
    try:
        for split, table, drives in (("train", train, train_drives), ("test", test, test_drives)):
            length = _check_shapes(table, len(inputs), len(targets), split)
            info = {"split": split, "inputs": inputs, "targets": targets, "timesteps": length,
                    "windows": table.height, "drives": drives, **(meta or {})}
            tmp = temp_path(out_dir / f"{split}.parquet")
            temps.append((f"{split}.parquet", tmp))
            table.select("drive", "segment", "t0_ns", "X", "Y").write_parquet(
                tmp, compression="zstd", metadata=encode_metadata(WINDOW_UNITS, {WINDOWS_META_KEY: info}))
        tmp = temp_path(out_dir / "norm.json")
        temps.append(("norm.json", tmp))
        tmp.write_text(json.dumps(norm, indent=2) + "\n", encoding="utf-8")
        load_norm_json(tmp)  # validates
        out = {}
        for name, t in temps:
            move_into_place(t, out_dir / name)
            out[name.split(".")[0]] = out_dir / name
        return out
    finally:
        for _, t in temps:
            t.unlink(missing_ok=True)


def _check_shapes(table: pl.DataFrame, n_in: int, n_out: int, split: str) -> int:
    xt, yt = table.schema["X"], table.schema["Y"]
    xs = getattr(xt, "shape", None)
    ys = getattr(yt, "shape", None)
    if not (xs and ys and len(xs) == 2 and len(ys) == 2 and xs[0] == ys[0]
            and xs[1] == n_in and ys[1] == n_out):
        raise ValueError(f"{split} windows: X {xt} / Y {yt} do not match {n_in} inputs and {n_out} targets")
    return int(xs[0])


def read_windows_meta(path: str | Path) -> dict[str, Any]:
    """The 'n2c.windows' metadata of a windows Parquet file."""
    raw = parquet_metadata(path).get(WINDOWS_META_KEY)
    if raw is None:
        raise ValueError(f"{path}: not a windows file (no '{WINDOWS_META_KEY}' metadata)")
    return json.loads(raw)


def _load_arrays(path: str | Path, norm: Mapping[str, Any] | None, normalise_targets: bool):
    meta = read_windows_meta(path)
    if norm is not None:
        inputs, targets = _feature_names(norm)
        if inputs != meta["inputs"] or targets != meta["targets"]:
            raise ValueError(f"{path}: windows hold inputs {meta['inputs']} / targets {meta['targets']}, "
                             f"the statistics are for {inputs} / {targets}")
    table = pl.read_parquet(path)
    X, Y = window_arrays(table)  # views of the decoded buffers
    if norm is not None:
        X = apply_norm(X, norm, "inputs")  # the one copy normalisation needs
        if normalise_targets:
            Y = apply_norm(Y, norm, "targets")
    return table, meta, X, Y


def _tensor(a: np.ndarray):
    import torch

    with warnings.catch_warnings():  # read-only views of a buffer that only this tensor references
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.from_numpy(a)


def load_windows(
    path: str | Path, norm: Mapping[str, Any] | None = None, *, normalise_targets: bool = False
):
    """(X, Y) float32 torch tensors [samples, timesteps, features] of a windows file.

    Without `norm` both tensors view the Parquet-decoded buffer (no copy). With `norm` the inputs are
    standardised into one new array (and the targets too if `normalise_targets`); Y stays a view.
    """
    _, _, X, Y = _load_arrays(path, norm, normalise_targets)
    return _tensor(X), _tensor(Y)


class WindowDataset:
    """Map-style dataset of a windows file for torch's DataLoader: item i is (X[i], Y[i]).

    Attributes: X, Y (tensors as from load_windows), drive, segment, t0_ns (numpy), inputs, targets,
    meta (the file's 'n2c.windows' metadata), table (the decoded polars table the views point into).
    """

    def __init__(self, path: str | Path, norm: Mapping[str, Any] | None = None, *,
                 normalise_targets: bool = False) -> None:
        self.path = Path(path)
        self.table, self.meta, X, Y = _load_arrays(path, norm, normalise_targets)
        self.X, self.Y = _tensor(X), _tensor(Y)
        self.drive = self.table["drive"].to_numpy()
        self.segment = self.table["segment"].to_numpy()
        self.t0_ns = self.table["t0_ns"].to_numpy()
        self.inputs, self.targets = list(self.meta["inputs"]), list(self.meta["targets"])

    def __len__(self) -> int:
        return int(self.X.shape[0])

    def __getitem__(self, i):
        return self.X[i], self.Y[i]
