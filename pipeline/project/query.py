"""SQL (DuckDB) over the pipeline's hive-partitioned Parquet, returned as a polars table (the library under
`n2c query`, whose command line is pipeline/cli/query.py).

Layouts under `root` (default `data/`) and the views each one gets:

  timeline  <root>/timeline/<dataset>/drive=<d>/part.parquet        view `timeline`
  decoded   <root>/decoded/<dataset>/drive=<d>/<MESSAGE>.parquet    one view per message (`SAS11`, ...)
  windows   <root>/windows/<dataset>/{train,test}.parquet           views `train` and `test`
  predictions <root>/predictions/<dataset>/<model>/drive=<d>/part.parquet  view `predictions` (+ `model`)

Every view starts with a `dataset` column: the directory name under the layout, written into the view as
a literal (one `read_parquet` per dataset directory, combined with UNION ALL BY NAME), so drives whose ids
collide across datasets (`train_01` of two cars) stay apart under `GROUP BY dataset, drive`. A file that
carries its own `dataset` column keeps its values (the directory name fills its NULLs) and is not given a
second one. Timeline and decoded views then have a `drive` column from the hive partition `drive=<d>`,
always VARCHAR (DuckDB's partition type guessing is off, so drive "007" stays "007", never the integer 7).
Files are combined by column name, so a drive or dataset that lacks an optional channel contributes NULLs
there, and a message view exists when any dataset has that message (the others contribute no rows). The
views are lazy: nothing but the Parquet footers is read until a query runs. The same files open in polars
with `pl.scan_parquet(".../drive=*/part.parquet", hive_partitioning=True, hive_schema={"drive": pl.String})`.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from pipeline.core.atomic import write_atomic
from pipeline.core.startup import lazy_import

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars

Layout = Literal["timeline", "decoded", "windows", "predictions"]
LAYOUTS: tuple[str, ...] = ("timeline", "decoded", "windows", "predictions")
FORMATS: tuple[str, ...] = ("table", "csv", "parquet")
WINDOW_SPLITS: tuple[str, ...] = ("train", "test")
MAX_COLUMNS_IN_ERROR = 24


class QueryError(Exception):
    """A query that cannot run (no data, bad SQL, bad output option): one line the user can act on."""


def _sql_str(path: str) -> str:
    return "'" + path.replace("'", "''") + "'"


def _ident(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _glob_literal(path: Path) -> str:
    """An absolute path with forward slashes, the prefix of a DuckDB glob pattern."""
    return path.resolve().as_posix()


_GLOB_CHARS = frozenset("*?[]{}")


def _files_arg(directory: Path, tail: str) -> str:
    """The first argument of read_parquet for the files `directory/tail` (a glob, or a list when the
    directory's own path holds glob characters DuckDB would expand)."""
    prefix = _glob_literal(directory)
    if not _GLOB_CHARS & set(prefix + tail.replace("drive=*/", "")):  # `drive=*` is the one glob meant
        return _sql_str(f"{prefix}/{tail}")
    return "[" + ", ".join(_sql_str(_glob_literal(f)) for f in sorted(directory.glob(tail))) + "]"


def _part_sql(con: Any, name: str, directory: Path, tail: str, *, hive: bool) -> str:
    """SELECT of one dataset directory: `dataset` first, then `drive` (hive), then the files' own columns.

    A `name` of the form "<dataset>/<model>" (the predictions layout) also gives a `model` column."""
    source = (
        f"read_parquet({_files_arg(directory, tail)}, hive_partitioning={'true' if hive else 'false'}, "
        f"{'hive_types_autocast=false, ' if hive else ''}union_by_name=true)"
    )
    cols = [r[0] for r in con.execute(f"DESCRIBE SELECT * FROM {source}").fetchall()]
    name, _, model = name.partition("/")
    literal = _sql_str(name)
    if "dataset" in cols:  # the file's own column wins where set; never a second `dataset`
        head = [f"coalesce(CAST(dataset AS VARCHAR), {literal}) AS dataset"]
    else:
        head = [f"{literal} AS dataset"]
    if model:
        head.append(f"{_sql_str(model)} AS model")
    lead = ["drive"] if "drive" in cols else []
    skip = [c for c in ("dataset", "drive") if c in cols]
    if len(skip) < len(cols):  # the files' own columns, in their order
        lead.append(f"* EXCLUDE ({', '.join(_ident(c) for c in skip)})" if skip else "*")
    select = ", ".join(head + [c if c.startswith("*") else _ident(c) for c in lead])
    return f"SELECT {select} FROM {source}"


def _view_sql(con: Any, view: str, parts: Sequence[tuple[str, Path, str]], *, hive: bool) -> str:
    """CREATE VIEW: one SELECT per dataset directory, combined by column name."""
    union = " UNION ALL BY NAME ".join(_part_sql(con, n, d, t, hive=hive) for n, d, t in parts)
    return f"CREATE VIEW {_ident(view)} AS {union}"


Source = tuple[list[tuple[str, Path, str]], bool]


def _sources(root: Path, layout: str) -> dict[str, Source]:
    """View name -> ([(dataset, its directory, file glob under it)], hive-partitioned) for the Parquet
    files present under root/layout, datasets in name order."""
    if layout not in LAYOUTS:
        raise QueryError(f"unknown dataset {layout!r}; expected one of: {', '.join(LAYOUTS)}")
    base = root / layout
    dirs = sorted(p for p in base.iterdir() if p.is_dir()) if base.is_dir() else []
    views: dict[str, Source] = {}
    if layout == "timeline":
        parts = [(d.name, d, "drive=*/part.parquet") for d in dirs if any(d.glob("drive=*/part.parquet"))]
        if parts:
            views["timeline"] = (parts, True)
    elif layout == "decoded":
        per_dataset = {d.name: (d, {p.stem for p in d.glob("drive=*/*.parquet")}) for d in dirs}
        for msg in sorted(set().union(*(names for _, names in per_dataset.values()))):
            parts = [
                (n, d, f"drive=*/{msg}.parquet") for n, (d, names) in per_dataset.items() if msg in names
            ]
            views[msg] = (parts, True)
    elif layout == "predictions":
        parts = [(f"{d.name}/{m.name}", m, "drive=*/part.parquet") for d in dirs
                 for m in sorted(p for p in d.iterdir() if p.is_dir()) if any(m.glob("drive=*/part.parquet"))]
        if parts:
            views["predictions"] = (parts, True)
    else:
        for split in WINDOW_SPLITS:
            parts = [(d.name, d, f"{split}.parquet") for d in dirs if (d / f"{split}.parquet").is_file()]
            if parts:
                views[split] = (parts, False)
    return views


def _layout_shape(layout: str) -> str:
    return {
        "timeline": "<dataset>/drive=<d>/part.parquet",
        "decoded": "<dataset>/drive=<d>/<MESSAGE>.parquet",
        "windows": "<dataset>/{train,test}.parquet",
        "predictions": "<dataset>/<model>/drive=<d>/part.parquet",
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
    for view, (parts, hive) in sources.items():
        try:
            con.execute(_view_sql(con, view, parts, hive=hive))
        except duckdb.Error as exc:
            con.close()
            where = ", ".join(str(d / t) for _, d, t in parts)
            raise QueryError(f"cannot open {where}: {_first_line(exc)}") from None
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
            missing = _MISSING_TABLE.match(_first_line(exc))
            if isinstance(exc, duckdb.CatalogException) and missing:
                raise QueryError(
                    _missing_table_hint(missing.group(1), root, dataset, list(_tables(con)))
                ) from None
            raise QueryError(
                f"SQL error: {_first_line(exc)} | available tables: {_describe_tables(_tables(con))}"
            ) from None
    finally:
        con.close()


_MISSING_TABLE = re.compile(r"Catalog Error: Table with name (.+?) does not exist!")
_WHAT_LAYOUT_HOLDS = {
    "timeline": "the timeline view",
    "decoded": "a decoded message",
    "windows": "a windows split",
    "predictions": "the predictions view",
}


def _missing_table_hint(name: str, root: str | os.PathLike, dataset: str, tables: list[str]) -> str:
    """`no table X in the <layout> views (tables: ...)`, plus which other layout has X, if one does."""
    shown = ", ".join(tables[:MAX_COLUMNS_IN_ERROR]) + (", ..." if len(tables) > MAX_COLUMNS_IN_ERROR else "")
    msg = f"no table {name} in the {dataset} views (tables: {shown})"
    for layout in LAYOUTS:
        if layout == dataset:
            continue
        try:
            names = _sources(Path(root), layout)
        except OSError:
            continue
        if any(n.lower() == name.lower() for n in names):  # DuckDB names are case-insensitive
            flag = "add --dataset" if dataset == "timeline" else "use --dataset"
            return f"{msg}; {name} is {_WHAT_LAYOUT_HOLDS[layout]}: {flag} {layout}"
    return msg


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
        with pl.Config(tbl_rows=max_rows, tbl_cols=-1, tbl_width_chars=250, fmt_str_lengths=60,
                       tbl_hide_dataframe_shape=True):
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
