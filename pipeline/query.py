"""`n2c query`: SQL (DuckDB) over the pipeline's hive-partitioned Parquet, returned as a polars table.

Layouts under `root` (default `data/`) and the views each one gets:

  timeline  <root>/timeline/<dataset>/drive=<d>/part.parquet        view `timeline`
  decoded   <root>/decoded/<dataset>/drive=<d>/<MESSAGE>.parquet    one view per message (`SAS11`, ...)
  windows   <root>/windows/<dataset>/{train,test}.parquet           views `train` and `test`

Every view starts with a `dataset` column (the directory name under the layout: it is not written as
`dataset=<name>`, so it is taken from the file path by a regular expression) and, for timeline and decoded,
a `drive` column from the hive partition `drive=<d>`, always VARCHAR (DuckDB's partition type guessing is
off, so drive "007" stays "007", never the integer 7). Files of one view are combined by column name, so a
drive that lacks an optional channel contributes NULLs there. The same files open in polars with
`pl.scan_parquet(".../drive=*/part.parquet", hive_partitioning=True, hive_schema={"drive": pl.String})`.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from pipeline._startup import lazy_import
from pipeline.atomic import write_atomic

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

Layout = Literal["timeline", "decoded", "windows"]
LAYOUTS: tuple[str, ...] = ("timeline", "decoded", "windows")
FORMATS: tuple[str, ...] = ("table", "csv", "parquet")
WINDOW_SPLITS: tuple[str, ...] = ("train", "test")
MAX_COLUMNS_IN_ERROR = 24
EXIT_OK = 0
EXIT_ERROR = 2


class QueryError(Exception):
    """A query that cannot run (no data, bad SQL, bad output option): one line the user can act on."""


def _sql_str(path: str) -> str:
    return "'" + path.replace("'", "''") + "'"


def _ident(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _glob_literal(path: Path) -> str:
    """An absolute path with forward slashes, the prefix of a DuckDB glob pattern."""
    return path.resolve().as_posix()


# the dataset directory: the path component above `drive=<d>/` (timeline, decoded) or above the file (windows)
_DATASET_UNDER_DRIVE = r"([^/\\]+)[/\\]drive=[^/\\]+[/\\][^/\\]+$"
_DATASET_ABOVE_FILE = r"([^/\\]+)[/\\][^/\\]+$"


def _view_sql(con: Any, view: str, pattern: str, *, hive: bool) -> str:
    """CREATE VIEW over a glob: `dataset` first, then `drive` (hive), then the files' own columns."""
    source = (
        f"read_parquet({_sql_str(pattern)}, hive_partitioning={'true' if hive else 'false'}, "
        f"{'hive_types_autocast=false, ' if hive else ''}union_by_name=true, filename=true)"
    )
    cols = [r[0] for r in con.execute(f"DESCRIBE SELECT * FROM {source}").fetchall()]
    regex = _DATASET_UNDER_DRIVE if hive else _DATASET_ABOVE_FILE
    head = [] if "dataset" in cols else [f"regexp_extract(filename, {_sql_str(regex)}, 1) AS dataset"]
    rest = [c for c in cols if c not in ("filename", "drive", "dataset")]
    lead = ["dataset"] if "dataset" in cols else []
    if "drive" in cols:
        lead.append("drive")
    select = ", ".join(head + [_ident(c) for c in lead + rest])
    return f"CREATE VIEW {_ident(view)} AS SELECT {select} FROM {source}"


def _sources(root: Path, layout: str) -> dict[str, tuple[str, bool]]:
    """View name -> (glob pattern, hive-partitioned) for the Parquet files present under root/layout."""
    base = root / layout
    lit = _glob_literal(base)
    if layout == "timeline":
        found = sorted(base.glob("*/drive=*/part.parquet"))
        return {"timeline": (f"{lit}/*/drive=*/part.parquet", True)} if found else {}
    if layout == "decoded":
        names = sorted({p.stem for p in base.glob("*/drive=*/*.parquet")})
        return {n: (f"{lit}/*/drive=*/{n}.parquet", True) for n in names}
    if layout == "windows":
        return {s: (f"{lit}/*/{s}.parquet", False) for s in WINDOW_SPLITS if any(base.glob(f"*/{s}.parquet"))}
    raise QueryError(f"unknown dataset {layout!r}; expected one of: {', '.join(LAYOUTS)}")


def _layout_shape(layout: str) -> str:
    return {
        "timeline": "<dataset>/drive=<d>/part.parquet",
        "decoded": "<dataset>/drive=<d>/<MESSAGE>.parquet",
        "windows": "<dataset>/{train,test}.parquet",
    }[layout]


def connect(root: str | os.PathLike = Path("data"), dataset: Layout = "timeline") -> Any:
    """An in-memory DuckDB connection with the views of one layout; QueryError when it holds no Parquet."""
    import duckdb

    if dataset not in LAYOUTS:
        raise QueryError(f"unknown dataset {dataset!r}; expected one of: {', '.join(LAYOUTS)}")
    root = Path(root)
    sources = _sources(root, dataset)
    if not sources:
        raise QueryError(
            f"no Parquet under {root / dataset} (expected {_layout_shape(dataset)}); run `dvc repro` first"
        )
    con = duckdb.connect(":memory:")
    for view, (pattern, hive) in sources.items():
        try:
            con.execute(_view_sql(con, view, pattern, hive=hive))
        except duckdb.Error as exc:
            con.close()
            raise QueryError(f"cannot open {pattern}: {_first_line(exc)}") from None
    return con


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _tables(con: Any) -> dict[str, list[str]]:
    views = [
        r[0]
        for r in con.execute(
            "SELECT view_name FROM duckdb_views() WHERE NOT internal ORDER BY view_name"
        ).fetchall()
    ]
    return {v: [r[0] for r in con.execute(f"DESCRIBE {_ident(v)}").fetchall()] for v in views}


def list_tables(root: str | os.PathLike = Path("data"), dataset: Layout = "timeline") -> dict[str, list[str]]:
    """Table (view) name -> column names of one layout, for `n2c query --schema`."""
    con = connect(root, dataset)
    try:
        return _tables(con)
    finally:
        con.close()


def _describe_tables(tables: dict[str, list[str]]) -> str:
    parts = []
    for name, cols in tables.items():
        shown = ", ".join(cols[:MAX_COLUMNS_IN_ERROR]) + (", ..." if len(cols) > MAX_COLUMNS_IN_ERROR else "")
        parts.append(f"{name}({shown})")
    return "; ".join(parts)


def run_query(
    sql: str, *, root: str | os.PathLike = Path("data"), dataset: Layout = "timeline"
) -> pl.DataFrame:
    """Run SQL over the views of one layout (see the module docstring) and return the result as polars.

    Raises QueryError with one line: no data yet, or DuckDB's message plus the tables and their columns.
    """
    import duckdb

    if not sql or not sql.strip():
        raise QueryError("empty SQL query")
    con = connect(root, dataset)
    try:
        try:
            rel = con.sql(sql)
            return rel.pl() if rel is not None else pl.DataFrame()
        except duckdb.Error as exc:
            raise QueryError(
                f"SQL error: {_first_line(exc)} | available tables: {_describe_tables(_tables(con))}"
            ) from None
    finally:
        con.close()


def format_result(
    df: pl.DataFrame, fmt: str = "table", out: str | os.PathLike | None = None, *, max_rows: int = 100
) -> str:
    """Render or write a query result; returns the text for stdout ('' when written to `out`).

    table: polars' text table (at most `max_rows` rows, with a note when cut), or written to `out`;
    csv: CSV text or file (list columns cannot be CSV); parquet: needs `out`. Files are written atomically.
    """
    if fmt not in FORMATS:
        raise QueryError(f"unknown format {fmt!r}; expected one of: {', '.join(FORMATS)}")
    target = Path(out) if out is not None else None
    if fmt == "parquet":
        if target is None:
            raise QueryError("--format parquet needs --out FILE")
        write_atomic(target, lambda tmp: df.write_parquet(tmp, compression="zstd"))
        return ""
    if fmt == "csv":
        nested = [c for c, t in df.schema.items() if t.is_nested()]
        if nested:
            raise QueryError(f"CSV cannot hold list/struct columns {nested}; use --format parquet --out FILE")
        text = df.write_csv()
    else:
        with pl.Config(tbl_rows=max_rows, tbl_cols=-1, tbl_width_chars=250, fmt_str_lengths=60):
            text = str(df) + "\n"
        if df.height > max_rows:
            text += f"({df.height} rows, {max_rows} shown; use --format csv or parquet for all)\n"
    if target is None:
        return text
    write_atomic(target, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return ""


def format_schema(tables: dict[str, list[str]]) -> str:
    """The `--schema` listing: one table per line with its columns."""
    return "".join(f"{name}: {', '.join(cols)}\n" for name, cols in tables.items())


def query_main(args: Any) -> int:
    """What `n2c query "SQL" [--dataset ...] [--format ...] [--out FILE] [--root data] [--schema]` runs.

    `args` is an argparse.Namespace-like object with `sql`, `dataset`, `format`, `out`, `root`, `schema`
    (missing attributes take the defaults). Prints the result or one error line; returns the exit code.
    """
    sql = getattr(args, "sql", None)
    dataset = getattr(args, "dataset", None) or "timeline"
    fmt = getattr(args, "format", None) or "table"
    out = getattr(args, "out", None)
    root = Path(getattr(args, "root", None) or "data")
    try:
        if getattr(args, "schema", False):
            sys.stdout.write(format_schema(list_tables(root, dataset)))
            return EXIT_OK
        if not sql:
            raise QueryError('no SQL given: n2c query "SELECT ..." (or --schema to list the tables)')
        text = format_result(run_query(sql, root=root, dataset=dataset), fmt, out)
    except QueryError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    sys.stdout.write(text)
    return EXIT_OK


def add_query_arguments(p: Any) -> None:
    """The `n2c query` options, on an argparse parser (the CLI and `python -m pipeline.query` share them)."""
    p.add_argument(
        "sql", nargs="?", help='SQL, e.g. "SELECT drive, avg(speed_mps) FROM timeline GROUP BY drive"'
    )
    p.add_argument("--dataset", choices=LAYOUTS, default="timeline", help="which layout's views to open")
    p.add_argument("--format", choices=FORMATS, default="table")
    p.add_argument("--out", type=Path, default=None, help="write the result to FILE instead of stdout")
    p.add_argument("--root", type=Path, default=Path("data"), help="data directory (default: data)")
    p.add_argument("--schema", action="store_true", help="list the tables and their columns")


def parse_args(argv: Sequence[str] | None = None) -> Any:
    """A standalone parser for `python -m pipeline.query`."""
    import argparse

    p = argparse.ArgumentParser(prog="n2c query", description="SQL over the pipeline's Parquet (DuckDB)")
    add_query_arguments(p)
    return p.parse_args(argv)


if __name__ == "__main__":
    sys.exit(query_main(parse_args()))
