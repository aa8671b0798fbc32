"""Windowing, drive splits, windows files and torch loaders against brute-force and numpy truth."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipeline.dataset import norm as F
from pipeline.dataset import splits as S
from pipeline.dataset import windows as W
from pipeline.timeline import resample as T
from tests.test_timeline import MS, T0, drive_channels, make_vehicle

STEP = 20 * MS
COLS = ("speed_mps", "steer_rad", "throttle", "brake", "torque")


def synthetic_timeline(rng, n: int = 1500, drive: str | None = None) -> pl.DataFrame:
    """Rows on a 50 Hz grid with missing steps, several segments and a few null/NaN feature values."""
    steps = np.cumsum(np.where(rng.random(n) < 0.01, rng.integers(2, 5, n), 1))
    seg = np.cumsum(rng.random(n) < 0.006).astype(np.int32)
    vals = {c: np.arange(n, dtype=np.float64) + 0.1 * k for k, c in enumerate(COLS)}
    vals["steer_rad"][rng.choice(n, 6, replace=False)] = np.nan
    df = pl.DataFrame({"t_ns": T0 + steps.astype(np.int64) * STEP, "segment": seg,
                       **{c: pl.Series(c, v, nan_to_null=False) for c, v in vals.items()}})
    df = df.with_columns(pl.when(pl.int_range(pl.len()).is_in(rng.choice(n, 5, replace=False).tolist()))
                         .then(None).otherwise(pl.col("brake")).alias("brake"))
    if drive is not None:
        df = df.with_columns(drive=pl.lit(drive))
    return df


def brute_starts(df: pl.DataFrame, length: int, stride: int) -> list[int]:
    t = df["t_ns"].to_list()
    seg = df["segment"].to_list()
    drive = df["drive"].to_list() if "drive" in df.columns else [None] * df.height
    rows = df.select(COLS).rows()
    valid = [s is not None and all(v is not None and np.isfinite(v) for v in r)
             for s, r in zip(seg, rows, strict=True)]
    n = df.height
    linked = [False] + [valid[i] and valid[i - 1] and seg[i] == seg[i - 1] and t[i] - t[i - 1] == STEP
                        and drive[i] == drive[i - 1] for i in range(1, n)]
    run_start, out = [0] * n, []
    for i in range(n):
        run_start[i] = run_start[i - 1] if linked[i] else i
    for s in range(n - length + 1):
        if valid[s] and all(linked[s + 1:s + length]) and (s - run_start[s]) % stride == 0:
            out.append(s)
    return out


@pytest.mark.parametrize(("length", "stride"), [(1, 1), (10, 1), (25, 7), (60, 60)])
def test_windows_never_cross_segments_gaps_or_nulls(length, stride):
    df = synthetic_timeline(np.random.default_rng(30 + length))
    starts = W.make_windows(df, length=length, stride=stride)
    assert starts.dtype == np.int64
    assert starts.tolist() == brute_starts(df, length, stride)
    assert starts.size > 10
    rows = starts[:, None] + np.arange(length)
    seg = df["segment"].to_numpy()[rows]
    assert (seg == seg[:, :1]).all()  # one segment per window
    t = df["t_ns"].to_numpy()[rows]
    assert (np.diff(t, axis=1) == STEP).all()  # consecutive grid steps
    vals = df.select(COLS).to_numpy()[rows]
    assert np.isfinite(vals).all()


def test_windows_never_cross_a_drive_boundary():
    a = pl.DataFrame({"t_ns": T0 + np.arange(100, dtype=np.int64) * STEP, "segment": np.zeros(100, np.int32),
                      **{c: np.arange(100, dtype=np.float64) for c in COLS}, "drive": ["a"] * 100})
    b = a.with_columns(t_ns=pl.col("t_ns") + 100 * STEP, drive=pl.lit("b"))  # seamless time and segment
    both = pl.concat([a, b])
    starts = W.make_windows(both, length=30, stride=10)
    assert starts.tolist() == [0, 10, 20, 30, 40, 50, 60, 70, 100, 110, 120, 130, 140, 150, 160, 170]
    assert starts.tolist() == brute_starts(both, 30, 10)


def test_windows_table_holds_exactly_the_source_rows():
    df = synthetic_timeline(np.random.default_rng(32))
    starts = W.make_windows(df, length=20, stride=5)
    wt = W.windows_table(df, starts, drive="d7", length=20)
    assert wt.schema["X"] == pl.Array(pl.Float32, (20, 2)) and wt.schema["Y"] == pl.Array(pl.Float32, (20, 3))
    assert wt["drive"].unique().to_list() == ["d7"] and wt.height == starts.size
    X, Y = wt["X"].to_numpy(), wt["Y"].to_numpy()
    for i in (0, starts.size // 2, starts.size - 1):
        s = int(starts[i])
        src = df.slice(s, 20)
        np.testing.assert_array_equal(
            X[i], src.select("speed_mps", "steer_rad").to_numpy().astype(np.float32))
        np.testing.assert_array_equal(
            Y[i], src.select("throttle", "brake", "torque").to_numpy().astype(np.float32))
        assert wt["t0_ns"][i] == df["t_ns"][s] and wt["segment"][i] == df["segment"][s]
    empty = W.windows_table(df, np.empty(0, np.int64), drive="d7", length=20)
    assert empty.height == 0 and empty.schema == wt.schema


def test_split_by_drive_is_disjoint_and_deterministic():
    drives = [f"drive_{i:02d}" for i in range(10)] + ["rain_01", "rain_02"]
    train, test = S.split_by_drive(drives, test_drives=["rain_*", "drive_03"])
    assert test == ["drive_03", "rain_01", "rain_02"]
    assert not set(train) & set(test) and sorted(train + test) == sorted(drives)
    a = S.split_by_drive(drives, test_fraction=0.25, seed=3)
    assert a == S.split_by_drive(list(reversed(drives)), test_fraction=0.25, seed=3)
    assert len(a[1]) == 3 and not set(a[0]) & set(a[1])
    assert S.split_by_drive(["x", "y"], test_fraction=0.01, seed=0)[1] in (["x"], ["y"])
    for bad in (dict(test_drives=["nope"]), dict(test_fraction=0.5), dict(test_drives=["*"]),
                dict(test_drives=["x"], test_fraction=0.5, seed=1)):
        with pytest.raises(ValueError):
            S.split_by_drive(drives + ["x"], **bad)
    with pytest.raises(ValueError, match="duplicate"):
        S.split_by_drive(["a", "a", "b"], test_drives=["b"])


@pytest.fixture(scope="module")
def drive_timelines():
    veh = make_vehicle()
    out = {}
    for k, name in enumerate(("d0", "d1", "d2")):
        gap = (3_000, 3_500) if k == 1 else None
        tl, _ = T.build_timeline(drive_channels(np.random.default_rng(40 + k), duration_s=8.0, gap=gap),
                                 veh, rate_hz=50)
        out[name] = tl
    return out


def test_files_norm_and_loaders_end_to_end(tmp_path, drive_timelines):
    import torch

    L = 25
    all_w = W.build_windows(drive_timelines, length=L, stride=3)
    train_d, test_d = S.split_by_drive(list(drive_timelines), test_drives=["d2"])
    train, test = S.select_drives(all_w, train_d), S.select_drives(all_w, test_d)
    norm = F.fit_norm(train)
    paths = W.write_windows(train, test, norm, tmp_path / "win", meta={"stride": 3, "rate_hz": 50})
    assert (sorted(p.name for p in (tmp_path / "win").iterdir())
            == ["norm.json", "test.parquet", "train.parquet"])
    meta = W.read_windows_meta(paths["train"])
    assert meta["inputs"] == ["speed_mps", "steer_rad"] and meta["timesteps"] == L and meta["stride"] == 3
    assert meta["drives"] == ["d0", "d1"] and W.read_windows_meta(paths["test"])["drives"] == ["d2"]
    assert T.read_units(paths["train"])["t0_ns"] == "ns (UTC epoch)"

    # norm.json == statistics recomputed from the training timelines' rows, gathered independently
    xs, ys = [], []
    for d in train_d:
        tl = drive_timelines[d]
        for s in W.make_windows(tl, length=L, stride=3):
            xs.append(tl.slice(int(s), L).select("speed_mps", "steer_rad").to_numpy().astype(np.float32))
            ys.append(tl.slice(int(s), L).select("throttle", "brake", "torque").to_numpy().astype(np.float32))
    x_raw, y_raw = np.stack(xs), np.stack(ys)
    saved = json.loads(paths["norm"].read_text())
    for k, name in enumerate(("speed_mps", "steer_rad")):
        col = x_raw[..., k].astype(np.float64)
        assert saved["inputs"][name]["mean"] == pytest.approx(col.mean(), rel=1e-12)
        assert saved["inputs"][name]["std"] == pytest.approx(col.std(), rel=1e-12)
    for k, name in enumerate(("throttle", "brake", "torque")):
        assert saved["targets"][name]["mean"] == pytest.approx(y_raw[..., k].astype(np.float64).mean(),
                                                               rel=1e-12)
    # windows of d1 respect its injected gap: none spans it
    d1 = S.select_drives(train, ["d1"])
    t0 = d1["t0_ns"].to_numpy()
    assert not ((t0 < T0 + 3_500 * MS) & (t0 + (L - 1) * STEP > T0 + 3_000 * MS)).any()

    X, Y = W.load_windows(paths["train"], saved)
    assert isinstance(X, torch.Tensor) and X.dtype == torch.float32
    assert tuple(X.shape) == (x_raw.shape[0], L, 2) and tuple(Y.shape) == (x_raw.shape[0], L, 3)
    mean = np.array([saved["inputs"][n]["mean"] for n in ("speed_mps", "steer_rad")])
    std = np.array([saved["inputs"][n]["std"] for n in ("speed_mps", "steer_rad")])
    np.testing.assert_allclose(X.numpy(), (x_raw - mean) / std, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(Y.numpy(), y_raw)

    ds = W.WindowDataset(paths["train"], saved)
    assert ds.Y.data_ptr() == ds.table["Y"].to_numpy().ctypes.data  # Y views the decoded buffer
    raw = W.WindowDataset(paths["train"])
    assert raw.X.data_ptr() == raw.table["X"].to_numpy().ctypes.data  # no norm: X is a view too
    np.testing.assert_array_equal(raw.X.numpy(), x_raw)
    assert len(ds) == x_raw.shape[0] and ds.inputs == ["speed_mps", "steer_rad"]
    xb, yb = next(iter(torch.utils.data.DataLoader(ds, batch_size=8, shuffle=False)))
    assert tuple(xb.shape) == (8, L, 2) and torch.equal(yb, Y[:8])
    assert set(ds.drive.tolist()) == {"d0", "d1"}


def test_write_windows_refuses_leaks_and_foreign_statistics(tmp_path, drive_timelines):
    all_w = W.build_windows(drive_timelines, length=10, stride=10)
    train, test = S.select_drives(all_w, ["d0", "d1"]), S.select_drives(all_w, ["d1", "d2"])
    with pytest.raises(ValueError, match="both"):
        W.write_windows(train, test, F.fit_norm(train), tmp_path)
    test = S.select_drives(all_w, ["d2"])
    with pytest.raises(ValueError, match="fitted on"):
        W.write_windows(train, test, F.fit_norm(all_w), tmp_path)  # statistics saw the test drive
    assert not list(tmp_path.iterdir())
    p1 = W.write_windows(train, test, F.fit_norm(train), tmp_path / "a")
    p2 = W.write_windows(train, test, F.fit_norm(train), tmp_path / "b")
    for k in ("train", "test", "norm"):
        assert p1[k].read_bytes() == p2[k].read_bytes()  # deterministic bytes
    other = dict(F.fit_norm(train), inputs={"speed_mps": {"mean": 0.0, "std": 1.0}})
    with pytest.raises(ValueError, match="inputs"):
        W.load_windows(p1["train"], other)


def test_importing_the_library_does_not_import_torch():
    code = ("import sys, pipeline.dataset.windows, pipeline.timeline.resample, pipeline.timeline.channels; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "False"
