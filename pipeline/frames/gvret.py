"""GVRET / SavvyCAN "native" CSV logs -> frames table, parsed on whole columns with polars.

SavvyCAN writes `Time Stamp,ID,Extended,Dir,Bus,LEN,D1,...,D8` (version 2; version 1 lacks `Dir`):
timestamps in microseconds (epoch microseconds when the capture used system time, otherwise since the
capture started), IDs in hex (`000001F4`, some tools write `0x000001F4`), `Extended` true/false, bus
numbers from 0, `LEN` data bytes and then one hex byte per column (SavvyCAN pads to 8 with `00`;
rows of CAN FD captures carry up to 64). The file has no FD column: a frame with more than 8 bytes is
FD. `Dir` (Rx/Tx) is not part of the frames table; both directions are kept.

The file is read with polars' CSV reader as all-string columns, one row per line (FD rows are longer
than the header, short rows get nulls), then parsed with column expressions; every bad row keeps its
line number for the report.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.core.startup import lazy_import
from pipeline.frames.common import fail_if_nothing_parsed, finish_frames, load_source
from pipeline.frames.schema import MAX_BAD_SHOWN, FrameReadError, ParseReport

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

_REQUIRED = ("TIME STAMP", "ID", "EXTENDED", "BUS", "LEN", "D1")
_EPOCH_US_2000 = 946_684_800_000_000  # a capture clock below this is "since capture start", not epoch
_MAX_COLUMNS = 6 + 64 + 2  # fixed columns, 64 FD data bytes, SavvyCAN's trailing comma (+1 to spare)


def _header_fields(line: str) -> list[str]:
    return [f.strip().upper() for f in line.strip().lstrip("\ufeff").split(",")]


def sniff_gvret(head: bytes) -> bool:
    """Whether the first bytes of a file are a GVRET/SavvyCAN CSV header."""
    text = head[:4096].decode("utf-8", errors="replace")
    for line in text.splitlines():
        if line.strip():
            fields = _header_fields(line)
            return all(f in fields for f in _REQUIRED)
    return False


def _blank(cols: list[str]) -> pl.Expr:
    """A row polars made from an empty or whitespace-only line."""
    return pl.col(cols[0]).fill_null("").str.strip_chars().eq("") & pl.all_horizontal(
        [pl.col(c).is_null() for c in cols[1:]]
    )


def read_gvret(source: str | Path | bytes, *, name: str | None = None) -> tuple[pl.DataFrame, ParseReport]:
    """Read a GVRET/SavvyCAN CSV log; t_ns = microseconds x 1000 (epoch, or capture-relative if small)."""
    raw_bytes, report = load_source(source, name)
    label = report.source
    cols = [f"c{i}" for i in range(_MAX_COLUMNS)]
    # one row per line (no quoting in this format): row index + 1 is the line number
    table = pl.read_csv(
        raw_bytes,
        has_header=False,
        schema=dict.fromkeys(cols, pl.String),
        quote_char=None,
        truncate_ragged_lines=True,
        missing_columns="insert",
        encoding="utf8-lossy",
    ).with_row_index("_pos", offset=1)
    n_lines = raw_bytes.count(b"\n") + (0 if raw_bytes.endswith(b"\n") else 1)
    if table.height != n_lines and raw_bytes:
        report.notes.append(f"CSV parser saw {table.height} rows in {n_lines} lines: line numbers may be off")
    table = table.filter(~_blank(cols))
    if table.height == 0:
        raise FrameReadError(f"{label}: empty file, expected a GVRET/SavvyCAN CSV log")
    header_no = int(table["_pos"][0])
    fields = [(v or "").strip().lstrip("\ufeff").upper() for v in table.row(0)[1:]]
    missing = [f for f in _REQUIRED if f not in fields]
    if missing:
        raise FrameReadError(
            f"{label}: line {header_no} is not a GVRET/SavvyCAN CSV header (missing {', '.join(missing)}); "
            "expected 'Time Stamp,ID,Extended,Dir,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8'"
        )
    at = {f: fields.index(f) for f in _REQUIRED}
    rows = table.slice(1)
    report.records = rows.height

    d1 = at["D1"]
    # stage 1: each field stripped and parsed once (eager select does not share sub-expressions)
    f = rows.select(
        "_pos",
        *(pl.col(cols[at[k]]).str.strip_chars().alias(k) for k in ("TIME STAMP", "BUS")),
        pl.col(cols[at["ID"]]).str.strip_chars().str.to_lowercase().str.strip_prefix("0x").alias("ID"),
        pl.col(cols[at["EXTENDED"]]).str.strip_chars().str.to_lowercase().alias("EXTENDED"),
        pl.col(cols[at["LEN"]]).str.strip_chars().str.to_integer(base=10, strict=False).alias("LEN"),
    )
    width = min(int(f.select(pl.col("LEN").clip(0, 64).max()).item() or 0), _MAX_COLUMNS - d1)
    f = f.with_columns(
        pl.col("ID").str.to_integer(base=16, strict=False).alias("_id"),
        *(rows[cols[d1 + k]].str.strip_chars().alias(f"_b{k}") for k in range(width)),
    )
    used = [pl.lit(k) < pl.col("LEN") for k in range(width)]
    byte = [pl.col(f"_b{k}") for k in range(width)]
    short = pl.any_horizontal([u & b.is_null() for u, b in zip(used, byte, strict=True)] or [pl.lit(False)])
    not_hex = pl.any_horizontal(
        [u & ~b.str.contains(r"^[0-9A-Fa-f]{1,2}$") for u, b in zip(used, byte, strict=True)]
        or [pl.lit(False)]
    )
    hex_text = pl.concat_str(
        [pl.when(u).then(b.str.zfill(2)).otherwise(pl.lit("")) for u, b in zip(used, byte, strict=True)]
        or [pl.lit("")],
        ignore_nulls=True,
    )
    ts_text, ext_text, bus_text, length = (
        pl.col("TIME STAMP"),
        pl.col("EXTENDED"),
        pl.col("BUS"),
        pl.col("LEN"),
    )
    parsed = f.select(
        "_pos",
        pl.coalesce(
            ts_text.str.to_integer(base=10, strict=False) * 1000,
            (ts_text.cast(pl.Float64, strict=False) * 1000.0).round().cast(pl.Int64, strict=False),
        ).alias("t_ns"),
        bus_text.alias("bus"),
        pl.col("_id").cast(pl.UInt32, strict=False).alias("id"),
        pl.when(ext_text.is_in(["true", "1"]))
        .then(True)
        .when(ext_text.is_in(["false", "0"]))
        .then(False)
        .otherwise(None)
        .alias("extended"),
        length.alias("dlc"),
        hex_text.str.decode("hex", strict=False).alias("data"),
        pl.when(ts_text.is_null() | ~ts_text.str.contains(r"^\d+(\.\d*)?$"))
        .then(pl.lit("Time Stamp is not a number of microseconds"))
        .when(pl.col("_id").is_null())
        .then(pl.lit("ID is not hexadecimal"))
        .when(ext_text.is_null() | ~ext_text.is_in(["true", "false", "1", "0"]))
        .then(pl.lit("Extended is not true/false"))
        .when(bus_text.is_null() | (bus_text.str.len_chars() == 0))
        .then(pl.lit("no Bus"))
        .when(length.is_null() | (length < 0) | (length > 64))
        .then(pl.lit("LEN is not a byte count 0..64"))
        .when(short)
        .then(pl.lit("fewer data columns than LEN"))
        .when(not_hex)
        .then(pl.lit("a data byte is not 1-2 hex digits"))
        .otherwise(None)
        .alias("_reason"),
    ).with_columns(
        (pl.col("dlc").fill_null(0) > 8).alias("fd"),
        pl.col("extended").fill_null(False),
        pl.col("dlc").fill_null(0),
    )
    # the report quotes the first few bad lines: rebuild just those, not a million good ones
    first_bad = parsed.filter(pl.col("_reason").is_not_null()).head(MAX_BAD_SHOWN)["_pos"]
    quoted = rows.filter(pl.col("_pos").is_in(first_bad.implode())).select(
        "_pos", pl.concat_str([pl.col(c) for c in cols], separator=",", ignore_nulls=True).alias("_raw")
    )
    parsed = parsed.with_columns(
        pl.col("_pos")
        .replace_strict(quoted["_pos"], quoted["_raw"], default=None, return_dtype=pl.String)
        .alias("_raw")
    )
    frames = finish_frames(parsed, report, what="line")
    report.frames = frames.height
    fail_if_nothing_parsed(report, label, "GVRET")
    if frames.height and int(frames["t_ns"].max()) < _EPOCH_US_2000 * 1000:  # type: ignore[arg-type]
        report.notes.append(
            "GVRET timestamps are below year 2000 as epoch microseconds: t_ns counts from capture start, "
            "not UTC"
        )
    report.notes.append("GVRET timestamps are microseconds: t_ns has 1 us resolution")
    return frames, report
