"""`n2c query`: SQL (DuckDB) over the pipeline's hive-partitioned Parquet (the library: project.query)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.cli.common import EXIT_OK, CliError, examples

EXAMPLES = (
    """
examples:
  n2c query "SELECT dataset, drive, count(*) AS rows, avg(speed_mps) AS mean_speed FROM timeline"""
    """ GROUP BY dataset, drive ORDER BY ALL"
  n2c query --dataset decoded "SELECT dataset, drive, max(CYL_PRES) FROM ESP12"""
    """ GROUP BY dataset, drive" --format csv
  n2c query --dataset windows "SELECT dataset, drive, count(*) FROM train GROUP BY dataset, drive"
  n2c query --schema
"""
)


def add_subparser(sub, add) -> None:
    """The `query` command, on the top-level parser's subparsers (`add` makes a command)."""
    from pipeline.project.query import FORMATS, LAYOUTS  # polars and duckdb stay unloaded until a query runs

    p = add("query", "SQL (DuckDB) over the hive-partitioned Parquet datasets: timeline, decoded, windows",
            examples(EXAMPLES))
    p.add_argument(
        "sql",
        nargs="?",
        help='SQL, e.g. "SELECT dataset, drive, avg(speed_mps) FROM timeline GROUP BY dataset, drive"',
    )
    p.add_argument("--dataset", choices=LAYOUTS, default="timeline", help="which layout's views to open")
    p.add_argument("--format", choices=FORMATS, default="table")
    p.add_argument("--out", type=Path, default=None, help="write the result to FILE instead of stdout")
    p.add_argument("--root", type=Path, default=Path("data"), help="data directory (default: data)")
    p.add_argument("--schema", action="store_true", help="list the tables and their columns")
    p.set_defaults(func=cmd_query)


def cmd_query(args: argparse.Namespace) -> int:
    """`n2c query "SQL" [--dataset ...] [--format ...] [--out FILE] [--root data] [--schema]`: print the
    result (or write it to --out); a query that cannot run is a CliError (one line, exit 2)."""
    from pipeline.project.query import QueryError, format_result, format_schema, list_tables, run_query

    root = Path(args.root)
    try:
        if args.schema:
            sys.stdout.write(format_schema(list_tables(root, args.dataset)))
            return EXIT_OK
        if not args.sql:
            raise QueryError('no SQL given: n2c query "SELECT ..." (or --schema to list the tables)')
        text = format_result(run_query(args.sql, root=root, dataset=args.dataset), args.format, args.out)
    except (QueryError, OSError) as exc:
        raise CliError(str(exc)) from None
    sys.stdout.write(text)
    return EXIT_OK
