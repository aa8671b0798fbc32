"""Resampling of decoded channels onto one uniform clock, gap segmentation and the camera frame join.

Everything is vectorised over whole columns (numpy searchsorted / fancy indexing); no Python loop runs
per sample. Timestamps are int64 UTC epoch nanoseconds throughout, and all time arithmetic is done on
int64 differences (float64 cannot hold an epoch in ns exactly: its resolution there is 256 ns), so
interpolation weights are exact to float64 precision.

Resampling rules (per channel, from the vehicle map):
  linear  continuous signals. The value at grid time g is interpolated between the bracketing samples
          t_l <= g <= t_r. NULL when the interval t_r - t_l exceeds the staleness limit (the signal has
          a gap there: nothing is interpolated across it), before the first sample and after the last
          (never extrapolated). A grid time equal to a sample time takes that sample exactly.
  hold    discrete signals (zero-order hold). The value at g is the newest sample at or before g; NULL
          when that sample is older than the staleness limit (g - t_l > stale), or before the first
          sample. Holding for up to `stale` after the last sample is the hold itself, not extrapolation.
Input samples need not be sorted: they are sorted stably by time. Samples with the same timestamp keep
the LAST one in arrival order (the newest transmission). Non-finite values (NaN/inf) are treated as
missing samples. Every such sample is counted in the report.

Segmentation: a row of the timeline is valid when every required channel is non-null there. Invalid
rows are DROPPED from the timeline by default (`keep_invalid=True` keeps them with a null `segment`),
and a maximal run of consecutive valid grid rows is one segment (numbered 0, 1, ... in time order).
Because a linear channel is null across any gap longer than its limit and a hold channel goes null
once its sample is stale, nothing is ever interpolated or held across a gap that splits segments.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np

from pipeline.core.atomic import temp_path, write_table_atomic, write_text_atomic  # noqa: F401 (re-exported)
from pipeline.core.startup import lazy_import
from pipeline.timeline import channels as features

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work
pa = lazy_import("pyarrow")
pq = lazy_import("pyarrow.parquet")

NS_PER_S = 1_000_000_000
NO_MATCH = -1  # nearest_join: no event within tolerance
MAX_GAPS_SHOWN = 100
UNITS_KEY = "n2c.units"
TIMELINE_META_KEY = "n2c.timeline"

# The timeline contract: column -> (polars dtype, unit). Extra optional channels follow the pose columns.
# The dtypes are named here and made on first use (TIMELINE_COLUMNS, TIMELINE_SCHEMA: PEP 562), so
# importing this module imports no polars.
_TIMELINE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("t_ns", "Int64", "ns (UTC epoch)"),
    ("t_s", "Float64", "s (from drive start t0_ns)"),
    ("segment", "Int32", "1 (contiguous piece id)"),
    ("speed_mps", "Float64", "m/s"),
    ("steer_rad", "Float64", "rad (steering wheel angle, ISO 8855: positive = left)"),
    ("throttle", "Float64", "1 [0,1]"),
    ("brake", "Float64", "1 [0,1]"),
    ("torque", "Float64", "1 [-1,1]"),
    ("wheel_speed_fl_mps", "Float64", "m/s"),
    ("wheel_speed_fr_mps", "Float64", "m/s"),
    ("wheel_speed_rl_mps", "Float64", "m/s"),
    ("wheel_speed_rr_mps", "Float64", "m/s"),
    ("frame", "Int64", "1 (camera frame index)"),
    ("x_m", "Float64", "m"),
    ("y_m", "Float64", "m"),
    ("yaw_rad", "Float64", "rad [-pi,pi)"),
)
TIMELINE_UNITS: dict[str, str] = {c: unit for c, _dtype, unit in _TIMELINE_COLUMNS}


def timeline_columns() -> dict[str, tuple[pl.DataType, str]]:
    """The timeline contract, column -> (polars dtype, unit), in column order (`TIMELINE_COLUMNS`)."""
    return {c: (getattr(pl, dtype), unit) for c, dtype, unit in _TIMELINE_COLUMNS}


def __getattr__(name: str):  # noqa: ANN202 - PEP 562: the polars-typed contract is built on first use
    if name == "TIMELINE_COLUMNS":
        globals()[name] = value = timeline_columns()
        return value
    if name == "TIMELINE_SCHEMA":
        globals()[name] = value = {c: v[0] for c, v in timeline_columns().items()}
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------------------------- samples


class Samples(NamedTuple):
    """A channel's samples sorted by time with unique timestamps, and what was done to get there."""

    t_ns: np.ndarray  # int64, strictly increasing
    values: np.ndarray  # float64, finite
    out_of_order: int  # samples that arrived with a timestamp earlier than one already seen
    duplicates: int  # samples dropped because a later one carried the same timestamp
    non_finite: int  # samples dropped because the value was NaN or infinite


def sort_samples(t_ns: np.ndarray, values: np.ndarray) -> Samples:
    """Sort samples stably by time, drop non-finite values and same-time duplicates (keep the last)."""
    t = np.asarray(t_ns)
    v = np.asarray(values, dtype=np.float64)
    if t.ndim != 1 or v.shape != t.shape:
        raise ValueError(f"t_ns and values must be 1-D of equal length, got {t.shape} and {v.shape}")
    if t.size and not np.issubdtype(t.dtype, np.integer):
        raise ValueError(f"t_ns must be integer nanoseconds, got dtype {t.dtype}")
    t = t.astype(np.int64, copy=False)
    finite = np.isfinite(v)
    non_finite = int(t.size - np.count_nonzero(finite))
    if non_finite:
        t, v = t[finite], v[finite]
    out_of_order = 0
    if t.size > 1:
        running_max = np.maximum.accumulate(t)
        out_of_order = int(np.count_nonzero(t[1:] < running_max[:-1]))
        if out_of_order:
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
    duplicates = 0
    if t.size > 1:
        keep = np.empty(t.size, dtype=bool)
        keep[-1] = True
        np.not_equal(t[1:], t[:-1], out=keep[:-1])  # the last of each run of equal times
        duplicates = int(t.size - np.count_nonzero(keep))
        if duplicates:
            t, v = t[keep], v[keep]
    return Samples(t, v, out_of_order, duplicates, non_finite)


# ------------------------------------------------------------------------------------------------ grid


def period_ns(rate_hz: float) -> int:
    """The grid period in whole nanoseconds for `rate_hz` (rounded: 30 Hz -> 33_333_333 ns)."""
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
    p = round(NS_PER_S / rate_hz)
    if p < 1:
        raise ValueError(f"rate_hz {rate_hz} is above 1 GHz")
    return int(p)


def make_grid(t_start_ns: int, t_end_ns: int, rate_hz: float) -> np.ndarray:
    """Uniform int64 ns grid of the whole multiples of the period inside [t_start_ns, t_end_ns]."""
    p = period_ns(rate_hz)
    first = -(-int(t_start_ns) // p) * p  # ceil to a multiple of the period
    last = (int(t_end_ns) // p) * p
    if last < first:
        return np.empty(0, dtype=np.int64)
    return np.arange(first, last + 1, p, dtype=np.int64)


# ---------------------------------------------------------------------------------------- resampling


def _resample_sorted(t: np.ndarray, v: np.ndarray, grid: np.ndarray, rule: str, stale_ns: int) -> np.ndarray:
    out = np.full(grid.shape, np.nan, dtype=np.float64)
    n = t.size
    if n == 0 or grid.size == 0:
        return out
    if rule == "hold":
        i = np.searchsorted(t, grid, side="right") - 1  # newest sample at or before g
        ok = i >= 0
        i_ok = i[ok]
        fresh = (grid[ok] - t[i_ok]) <= stale_ns
        idx = np.flatnonzero(ok)[fresh]
        out[idx] = v[i_ok[fresh]]
        return out
    if rule != "linear":
        raise ValueError(f"unknown resample rule {rule!r}: expected 'linear' or 'hold'")
    r = np.searchsorted(t, grid, side="left")  # first sample at or after g
    rc = np.minimum(r, n - 1)
    exact = (r < n) & (t[rc] == grid)
    out[exact] = v[rc[exact]]
    inner = np.flatnonzero(~exact & (r > 0) & (r < n))
    right = r[inner]
    left = right - 1
    span = t[right] - t[left]  # int64, > 0 because timestamps are unique
    ok = span <= stale_ns
    inner, left, right, span = inner[ok], left[ok], right[ok], span[ok]
    w = (grid[inner] - t[left]).astype(np.float64) / span.astype(np.float64)
    out[inner] = v[left] + (v[right] - v[left]) * w
    return out


def resample_channel(
    t_ns: np.ndarray,
    values: np.ndarray,
    grid_ns: np.ndarray,
    *,
    rule: Literal["linear", "hold"],
    stale_ns: int,
) -> np.ndarray:
    """Resample one channel onto `grid_ns` by `rule`; float64 with NaN where the value is unknown/stale.

    See the module docstring for the exact rules. Unsorted input and duplicated timestamps are handled
    (use `sort_samples` directly to get the counts).
    """
    if stale_ns < 0:
        raise ValueError(f"stale_ns must be >= 0, got {stale_ns}")
    s = sort_samples(t_ns, values)
    grid = np.asarray(grid_ns, dtype=np.int64)
    return _resample_sorted(s.t_ns, s.values, grid, rule, int(stale_ns))


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) into [-pi, pi)."""
    return np.mod(np.asarray(a, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi


def resample_angle(
    t_ns: np.ndarray, angle_rad: np.ndarray, grid_ns: np.ndarray, *, rule: str = "linear", stale_ns: int
) -> np.ndarray:
    """Resample an angle: unwrap the sorted samples, interpolate, wrap back into [-pi, pi)."""
    s = sort_samples(t_ns, angle_rad)
    unwrapped = np.unwrap(s.values)
    out = _resample_sorted(s.t_ns, unwrapped, np.asarray(grid_ns, dtype=np.int64), rule, int(stale_ns))
    return wrap_angle(out)


def sample_gaps(t_sorted_ns: np.ndarray, stale_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Start and end times (ns) of every interval between consecutive samples longer than `stale_ns`."""
    if t_sorted_ns.size < 2:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    d = np.diff(t_sorted_ns)
    i = np.flatnonzero(d > stale_ns)
    return t_sorted_ns[i], t_sorted_ns[i + 1]


# ------------------------------------------------------------------------------------------ segments


def segment_ids(valid_mask_required: np.ndarray) -> np.ndarray:
    """Segment id per row: consecutive valid rows share an id (0, 1, ...); invalid rows get -1.

    `valid_mask_required` is bool, shape (rows,) or (rows, channels); with 2-D input a row is valid
    only when every required channel is valid there.
    """
    m = np.asarray(valid_mask_required, dtype=bool)
    if m.ndim == 2:
        m = m.all(axis=1)
    elif m.ndim != 1:
        raise ValueError(f"valid mask must be 1-D or 2-D, got shape {m.shape}")
    starts = m.copy()
    starts[1:] &= ~m[:-1]
    seg = np.cumsum(starts, dtype=np.int64) - 1
    seg[~m] = -1
    return seg.astype(np.int32)


def run_lengths(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start index and length of each maximal run of equal values in `ids`."""
    ids = np.asarray(ids)
    if ids.size == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    change = np.flatnonzero(ids[1:] != ids[:-1]) + 1
    starts = np.concatenate(([0], change)).astype(np.int64)
    lengths = np.diff(np.concatenate((starts, [ids.size]))).astype(np.int64)
    return starts, lengths


# ---------------------------------------------------------------------------------------- frame join


def nearest_join(
    grid_ns: np.ndarray, event_ns: np.ndarray, event_index: np.ndarray | None = None, tol_ns: int = 0
) -> np.ndarray:
    """For each grid time the index of the nearest event within `tol_ns`, else NO_MATCH (-1).

    `event_index` (default 0..n-1, e.g. the camera frame number) must be >= 0. Ties go to the earlier
    event; events with the same timestamp resolve to the first one given.
    """
    grid = np.asarray(grid_ns, dtype=np.int64)
    ev = np.asarray(event_ns, dtype=np.int64)
    idx = np.arange(ev.size, dtype=np.int64) if event_index is None else np.asarray(event_index, np.int64)
    if idx.shape != ev.shape:
        raise ValueError(f"event_index has shape {idx.shape}, event_ns {ev.shape}")
    if idx.size and idx.min() < 0:
        raise ValueError("event_index must be >= 0 (-1 is the no-match marker)")
    if tol_ns < 0:
        raise ValueError(f"tol_ns must be >= 0, got {tol_ns}")
    out = np.full(grid.shape, NO_MATCH, dtype=np.int64)
    if ev.size == 0 or grid.size == 0:
        return out
    order = np.argsort(ev, kind="stable")
    ev, idx = ev[order], idx[order]
    first = np.ones(ev.size, dtype=bool)
    first[1:] = ev[1:] != ev[:-1]
    ev, idx = ev[first], idx[first]
    n = ev.size
    r = np.searchsorted(ev, grid, side="left")  # ev[r] >= g > ev[r-1]
    big = np.iinfo(np.int64).max
    d_right = np.where(r < n, ev[np.minimum(r, n - 1)] - grid, big)
    d_left = np.where(r > 0, grid - ev[np.maximum(r - 1, 0)], big)
    take_left = d_left <= d_right
    pick = np.where(take_left, r - 1, r)
    dist = np.where(take_left, d_left, d_right)
    hit = dist <= tol_ns
    out[hit] = idx[pick[hit]]
    return out


# ------------------------------------------------------------------------------------------- report


@dataclass
class ChannelReport:
    """What happened to one channel on the way onto the grid."""

    rule: str
    stale_s: float
    required: bool
    samples: int = 0
    out_of_order: int = 0
    duplicates: int = 0
    non_finite: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    coverage: float = 0.0  # fraction of grid rows where the channel is non-null
    gaps: int = 0  # intervals between samples longer than stale_s
    longest_gap_s: float = 0.0
    gap_positions_ns: list[list[int]] = field(default_factory=list)  # first MAX_GAPS_SHOWN [start, end]


@dataclass
class TimelineReport:
    """Coverage, gaps, segments and clipping of one drive's timeline (JSON-ready via `to_dict`)."""

    rate_hz: float
    period_ns: int
    t0_ns: int | None
    grid_rows: int
    rows: int  # rows in the returned timeline
    invalid_rows: int  # grid rows where a required channel is null (dropped unless keep_invalid)
    channels: dict[str, ChannelReport] = field(default_factory=dict)
    missing_channels: list[str] = field(default_factory=list)  # optional channels of the map not given
    ignored_channels: list[str] = field(default_factory=list)  # given but not in the vehicle map
    segments: int = 0
    segment_lengths: list[int] = field(default_factory=list)  # rows per segment, in time order
    clipped: dict[str, int] = field(default_factory=dict)  # per feature column: values clipped to range
    frames_given: int = 0
    frame_rows_matched: int = 0
    frames_used: int = 0  # distinct frames referenced by the timeline
    pose_coverage: float | None = None
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ------------------------------------------------------------------------------------ build_timeline


def _stale_ns(stale_s: float) -> int:
    return int(round(float(stale_s) * NS_PER_S))


def build_timeline(
    channels: Mapping[str, tuple[np.ndarray, np.ndarray]],
    vehicle: Any,
    *,
    rate_hz: float,
    frames_t_ns: np.ndarray | None = None,
    frames_index: np.ndarray | None = None,
    frame_tol_ns: int | None = None,
    pose: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    pose_stale_s: float = 0.5,
    t_start_ns: int | None = None,
    t_end_ns: int | None = None,
    values_are_si: bool = False,
    keep_invalid: bool = False,
) -> tuple[pl.DataFrame, TimelineReport]:
    """Resample a drive's channels onto a uniform `rate_hz` clock and derive the timeline contract.

    `channels` maps canonical channel names (the vehicle map's keys) to (t_ns int64, values) with the
    DECODED DBC values (converted with `Channel.to_si`; pass `values_are_si=True` if already SI).
    The grid spans the required channels' samples (override with t_start_ns/t_end_ns); `t_s` counts
    from its first point t0_ns. `frames_t_ns` are camera frame times (frame number = position, or
    `frames_index`), joined to the nearest grid row within `frame_tol_ns` (default: one grid period).
    `pose` is (t_ns, x_m, y_m, yaw_rad), linearly resampled (yaw unwrapped) with `pose_stale_s`.
    Returns the timeline (columns TIMELINE_COLUMNS + optional extras) and a TimelineReport.
    """
    vchannels: Mapping[str, Any] = vehicle.channels
    required = [n for n, c in vchannels.items() if c.required]
    missing_required = [n for n in required if n not in channels]
    if missing_required:
        name = getattr(vehicle, "name", "?")
        raise ValueError(f"vehicle {name}: required channel(s) {missing_required} not provided "
                         f"(given: {sorted(channels)})")
    p = period_ns(rate_hz)

    sorted_samples = {n: sort_samples(*channels[n]) for n in vchannels if n in channels}
    span_from = [s for n, s in sorted_samples.items() if n in required and s.t_ns.size] or \
        [s for s in sorted_samples.values() if s.t_ns.size]
    if t_start_ns is None:
        t_start_ns = min((int(s.t_ns[0]) for s in span_from), default=0)
    if t_end_ns is None:
        t_end_ns = max((int(s.t_ns[-1]) for s in span_from), default=-1)
    grid = make_grid(t_start_ns, t_end_ns, rate_hz)
    n_grid = grid.size

    report = TimelineReport(rate_hz=float(rate_hz), period_ns=p, t0_ns=int(grid[0]) if n_grid else None,
                            grid_rows=n_grid, rows=0, invalid_rows=0)
    report.missing_channels = [n for n in vchannels if n not in channels and n not in required]
    report.ignored_channels = sorted(n for n in channels if n not in vchannels)

    si_on_grid: dict[str, np.ndarray] = {}
    for name, s in sorted_samples.items():
        ch = vchannels[name]
        if ch.resample not in ("linear", "hold"):
            raise ValueError(f"channel {name}: resample rule {ch.resample!r}, expected 'linear' or 'hold'")
        stale = _stale_ns(ch.stale_s)
        vals = s.values if values_are_si else np.asarray(ch.to_si(s.values), dtype=np.float64)
        on_grid = _resample_sorted(s.t_ns, vals, grid, ch.resample, stale)
        si_on_grid[name] = on_grid
        g0, g1 = sample_gaps(s.t_ns, stale)
        longest = int((g1 - g0).max()) if g0.size else 0
        report.channels[name] = ChannelReport(
            rule=ch.resample, stale_s=float(ch.stale_s), required=bool(ch.required),
            samples=int(np.asarray(channels[name][0]).size), out_of_order=s.out_of_order,
            duplicates=s.duplicates, non_finite=s.non_finite,
            first_ns=int(s.t_ns[0]) if s.t_ns.size else None,
            last_ns=int(s.t_ns[-1]) if s.t_ns.size else None,
            coverage=float(np.count_nonzero(~np.isnan(on_grid)) / n_grid) if n_grid else 0.0,
            gaps=int(g0.size), longest_gap_s=longest / NS_PER_S,
            gap_positions_ns=np.stack([g0, g1], axis=1)[:MAX_GAPS_SHOWN].tolist(),
        )

    valid = np.ones(n_grid, dtype=bool)
    for name in required:
        valid &= ~np.isnan(si_on_grid[name])
    seg = segment_ids(valid)
    cols, report.clipped = features.channel_features(si_on_grid, vchannels, n_grid,
                                                     None if keep_invalid else valid)
    report.invalid_rows = int(n_grid - np.count_nonzero(valid))

    frame = np.full(n_grid, NO_MATCH, dtype=np.int64)
    if frames_t_ns is not None:
        tol = p if frame_tol_ns is None else int(frame_tol_ns)
        frame = nearest_join(grid, frames_t_ns, frames_index, tol)
        report.frames_given = int(np.asarray(frames_t_ns).size)
    x = y = yaw = np.full(n_grid, np.nan)
    if pose is not None:
        pt, px, py, pyaw = pose
        stale = _stale_ns(pose_stale_s)
        x = resample_channel(pt, px, grid, rule="linear", stale_ns=stale)
        y = resample_channel(pt, py, grid, rule="linear", stale_ns=stale)
        yaw = resample_angle(pt, pyaw, grid, stale_ns=stale)

    keep = slice(None) if keep_invalid else valid
    t_kept = grid[keep]
    t0 = report.t0_ns or 0
    data: dict[str, pl.Series] = {
        "t_ns": pl.Series("t_ns", t_kept, dtype=pl.Int64),
        "t_s": pl.Series("t_s", (t_kept - t0).astype(np.float64) / NS_PER_S, dtype=pl.Float64),
        "segment": pl.Series("segment", seg[keep], dtype=pl.Int32),
    }
    extra = {"frame": frame, "x_m": x, "y_m": y, "yaw_rad": yaw}
    for name, (dtype, _unit) in timeline_columns().items():
        if name in data:
            continue
        arr = cols[name] if name in cols else extra[name]
        data[name] = _series(name, arr[keep], dtype)
    for name in cols:
        if name not in data:
            data[name] = _series(name, cols[name][keep], pl.Float64)
    df = pl.DataFrame(data)
    if keep_invalid:
        df = df.with_columns(pl.when(pl.col("segment") >= 0).then(pl.col("segment")).otherwise(None)
                             .cast(pl.Int32).alias("segment"))
    report.rows = df.height
    starts, lengths = run_lengths(seg[valid])
    report.segments = int(starts.size)
    report.segment_lengths = lengths.tolist()
    matched = frame[valid]
    report.frame_rows_matched = int(np.count_nonzero(matched != NO_MATCH))
    report.frames_used = int(np.unique(matched[matched != NO_MATCH]).size)
    if pose is not None:
        report.pose_coverage = float(np.count_nonzero(~np.isnan(x[valid])) / max(1, int(valid.sum())))
    if n_grid == 0:
        report.notes.append("empty grid: no samples in the requested span")
    return df, report


def _series(name: str, arr: np.ndarray, dtype: pl.DataType) -> pl.Series:
    if dtype == pl.Int64 and name == "frame":
        return pl.Series(name, arr, dtype=pl.Int64).scatter(np.flatnonzero(arr == NO_MATCH), None)
    return pl.Series(name, arr, dtype=dtype, nan_to_null=True)


def timeline_units(df: pl.DataFrame, vehicle: Any | None = None) -> dict[str, str]:
    """Units of every column of a timeline: the contract's, then the extra channels' SI units."""
    extra = features.extra_column_units(vehicle.channels) if vehicle is not None else {}
    units = {}
    for c in df.columns:
        if c in TIMELINE_UNITS:
            units[c] = TIMELINE_UNITS[c]
        elif c in extra:
            units[c] = extra[c]
    return units


# ------------------------------------------------------------------------------------- parquet + units


def with_units(df: pl.DataFrame, units: Mapping[str, str],
               metadata: Mapping[str, Any] | None = None) -> pa.Table:
    """Arrow table of `df` with each column's unit as field metadata {'unit': ...} and all units (JSON)
    under the schema key 'n2c.units'; `metadata` values (JSON-encoded unless str) are added too."""
    lacking = [c for c in df.columns if c not in units]
    if lacking:
        raise ValueError(f"no unit given for column(s) {lacking}")
    table = df.to_arrow()
    fields = [f.with_metadata({b"unit": units[f.name].encode()}) for f in table.schema]
    meta = encode_metadata({c: units[c] for c in df.columns}, metadata)
    return table.cast(pa.schema(fields, metadata=meta))


def write_timeline(
    df: pl.DataFrame,
    path: str | Path,
    *,
    report: TimelineReport | None = None,
    vehicle: Any | None = None,
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write a timeline to Parquet atomically with units, t0_ns/rate and the report in the metadata."""
    meta: dict[str, Any] = dict(metadata or {})
    if report is not None:
        meta[TIMELINE_META_KEY] = {"t0_ns": report.t0_ns, "rate_hz": report.rate_hz,
                                   "period_ns": report.period_ns}
        meta["n2c.timeline_report"] = report.to_dict()
    if vehicle is not None:
        meta.setdefault("n2c.vehicle", getattr(vehicle, "name", ""))
    return write_table_atomic(with_units(df, timeline_units(df, vehicle), meta), path)


def parquet_metadata(path: str | Path) -> dict[str, str]:
    """The key/value metadata in a Parquet file's footer (what pyarrow and polars writers both fill)."""
    raw = pq.ParquetFile(path).metadata.metadata or {}
    return {k.decode(): v.decode() for k, v in raw.items() if k != b"ARROW:schema"}


def encode_metadata(units: Mapping[str, str] | None, metadata: Mapping[str, Any] | None) -> dict[str, str]:
    """Footer metadata: units under 'n2c.units', other values JSON-encoded unless already str."""
    meta = {UNITS_KEY: json.dumps(dict(units))} if units is not None else {}
    for k, v in (metadata or {}).items():
        meta[k] = v if isinstance(v, str) else json.dumps(v, sort_keys=True)
    return meta


def read_units(path: str | Path) -> dict[str, str]:
    """The column units stored under 'n2c.units' in a Parquet file's metadata."""
    raw = parquet_metadata(path).get(UNITS_KEY)
    if raw is None:
        raise ValueError(f"{path}: no '{UNITS_KEY}' metadata (not written by n2c?)")
    return json.loads(raw)
