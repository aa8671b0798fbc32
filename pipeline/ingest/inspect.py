"""Per-bus, per-ID statistics of a frames table: what `n2c inspect` shows and the quality report reuses."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pipeline.dbc.load import BusDbcs
from pipeline.core.startup import lazy_import

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work


def rate_hz_expr() -> pl.Expr:
    """Mean frame rate (Hz) from the columns frames (UInt32), first_ns and last_ns; null for one frame."""
    return (pl.when(pl.col("frames") > 1)
            .then((pl.col("frames") - 1) / ((pl.col("last_ns") - pl.col("first_ns")) / 1e9))
            .otherwise(None))


def frame_stats(frames: pl.DataFrame, names: Mapping[tuple[str, int], str] | None = None) -> pl.DataFrame:
    """Frames, mean rate (Hz), period mean/jitter (ms), DLCs and first/last time per (bus, id).

    `names` maps (bus, id) to a decoded message name; IDs absent from it are reported as `unknown`.
    Jitter is the standard deviation of the inter-frame period, computed over frames sorted by time.
    """
    per = (
        frames.select("t_ns", "bus", "id", "extended", "dlc")
        .sort("bus", "id", "t_ns")
        .with_columns(dt_ns=pl.col("t_ns").diff().over("bus", "id"))
        .group_by("bus", "id", maintain_order=True)
        .agg(
            pl.len().alias("frames"),
            pl.col("extended").first(),
            pl.col("dlc").unique().sort().alias("dlcs"),
            pl.col("t_ns").min().alias("first_ns"),
            pl.col("t_ns").max().alias("last_ns"),
            (pl.col("dt_ns").mean() / 1e6).alias("period_ms"),
            (pl.col("dt_ns").std() / 1e6).alias("jitter_ms"),
        )
        .with_columns(rate_hz=rate_hz_expr())
    )
    lookup = names or {}
    keys = list(zip(per["bus"].to_list(), per["id"].to_list(), strict=True))
    per = per.with_columns(message=pl.Series([lookup.get(k, "unknown") for k in keys], dtype=pl.String))
    return per.select(
        "bus", "id", "extended", "message", "frames", "rate_hz", "period_ms", "jitter_ms", "dlcs",
        pl.from_epoch("first_ns", time_unit="ns").dt.replace_time_zone("UTC").alias("first"),
        pl.from_epoch("last_ns", time_unit="ns").dt.replace_time_zone("UTC").alias("last"),
    ).sort("bus", "id")


def format_stats(stats: pl.DataFrame) -> str:
    """Render frame statistics as a fixed-width text table (IDs in hex, times in UTC)."""
    header = (f"{'bus':<6} {'id':>10} {'message':<22} {'frames':>9} {'rate_Hz':>9} {'jitter_ms':>9} "
              f"{'dlc':<8} first -> last (UTC)")
    lines = [header, "-" * len(header)]
    for r in stats.iter_rows(named=True):
        ident = f"{r['id']:08X}x" if r["extended"] else f"{r['id']:03X}"
        rate = f"{r['rate_hz']:.2f}" if r["rate_hz"] is not None else "-"
        jit = f"{r['jitter_ms']:.3f}" if r["jitter_ms"] is not None else "-"
        dlcs = ",".join(str(d) for d in r["dlcs"])
        first = r["first"].strftime("%Y-%m-%d %H:%M:%S.%f")
        last = r["last"].strftime("%H:%M:%S.%f")
        lines.append(
            f"{r['bus']:<6} {ident:>10} {r['message'][:22]:<22} {r['frames']:>9} {rate:>9} {jit:>9} "
            f"{dlcs:<8} {first} -> {last}"
        )
    return "\n".join(lines)


def dbc_fit_warnings(frames: pl.DataFrame, dbcs: BusDbcs, *, source: str, j1939: bool = False) -> list[str]:
    """Where the DBCs and a frames table do not fit: `ingest.decode_files.fit_warnings` over its counts."""
    from pipeline.ingest.decode_files import FrameCounts, fit_warnings

    counts = FrameCounts()
    counts.add_frames(frames)
    return fit_warnings(counts, dbcs, source=source, j1939=j1939)
