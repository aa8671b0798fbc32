"""`n2c report show|diff`: the metrics tables (reports/metrics/<table>.json) rendered, and compared between
two git revisions cell by cell (pipeline.report.tables, pipeline.report.diff)."""

from __future__ import annotations

import argparse
import sys

from pipeline.cli.common import EXIT_OK, HELP_FORMAT, CliError, examples

EXAMPLES = """
examples:
  n2c report show                               # every table of reports/metrics/, aligned
  n2c report show table1 --format markdown      # one table as in reports/README.md
  n2c report diff HEAD~1 HEAD                   # the cells the last commit changed
  n2c report diff main workspace --table table1 # the working tree against main, one table
  n2c report diff v1 v2 --all --format markdown # every cell, as Markdown
"""

FORMATS = ("terminal", "markdown")


def add_subparser(sub, add) -> None:
    """The `report` command, on the top-level parser's subparsers (`add` makes a command)."""
    epilog = examples(EXAMPLES)
    p = add("report", "the metrics tables (reports/metrics/*.json): show them, diff two revisions", epilog)
    rsub = p.add_subparsers(dest="report_command", metavar="ACTION", required=True)
    c = rsub.add_parser("show", help="render the tables from their metrics files", epilog=epilog,
                        formatter_class=HELP_FORMAT)
    c.add_argument("tables", nargs="*", metavar="TABLE", help="tables to show (default: all)")
    c.add_argument("--format", choices=FORMATS, default="terminal")
    c.add_argument("--metrics-dir", default="reports/metrics", help="default reports/metrics")
    c.set_defaults(func=cmd_report_show)
    c = rsub.add_parser("diff", help="the cells that differ between two revisions", epilog=epilog,
                        formatter_class=HELP_FORMAT)
    c.add_argument("rev_a", metavar="REV_A", help="a git revision, or `workspace` (the working tree)")
    c.add_argument("rev_b", metavar="REV_B", help="a git revision, or `workspace`")
    c.add_argument("--table", action="append", default=None, metavar="NAME",
                   help="only this table (file stem; repeatable)")
    c.add_argument("--all", action="store_true", help="every cell, not only the changed ones")
    c.add_argument("--rtol", type=float, default=1e-6,
                   help="relative change under which a cell counts as unchanged (default 1e-6; 0: exact)")
    c.add_argument("--format", choices=FORMATS, default="terminal")
    c.add_argument("--metrics-dir", default="reports/metrics", help="default reports/metrics")
    c.set_defaults(func=cmd_report_diff)


# ------------------------------------------------------------------------------------------------- show


def cmd_report_show(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pipeline.report.tables import SPECS, TableSpec, load_metrics, render_markdown, render_terminal

    mdir = Path(args.metrics_dir)
    files = {p.stem: p for p in sorted(mdir.glob("*.json"))} if mdir.is_dir() else {}
    specs = {s.name: s for s in SPECS}
    names = args.tables or [*specs, *(n for n in files if n not in specs)]
    unknown = [n for n in names if n not in specs and n not in files]
    if unknown:
        raise CliError(f"no table '{unknown[0]}': no spec and no {mdir / (unknown[0] + '.json')} "
                       f"(tables: {', '.join(sorted(set(specs) | set(files))) or 'none'})")
    parts = []
    for name in names:
        spec = specs.get(name) or TableSpec(name=name, title=name)
        if name not in files:
            parts.append(f"{spec.title}\nnot computed yet ({mdir / (name + '.json')} is missing)\n")
            continue
        try:
            metrics = load_metrics(files[name])
        except (OSError, ValueError) as exc:
            raise CliError(str(exc)) from exc
        parts.append(render_markdown(spec, metrics) if args.format == "markdown" else
                     render_terminal(spec, metrics))
    sys.stdout.write("\n".join(parts))
    return EXIT_OK


# ------------------------------------------------------------------------------------------------- diff


def _signed(v: float | None, digits: int = 4) -> str:
    from pipeline.report.tables import format_number

    s = format_number(v, digits)
    return "+" + s if v is not None and v > 0 else s


def _relative(r: float | None) -> str:
    from pipeline.report.tables import MISSING

    return MISSING if r is None else f"{100 * r:+.3g}%"


def _summary(t, rev_a: str, rev_b: str) -> str:
    if t.status == "added":
        return f"added in {rev_b} ({t.n_cells} cells)"
    if t.status == "removed":
        return f"removed in {rev_b} ({t.n_cells} cells at {rev_a})"
    if t.status == "unchanged":
        return f"unchanged ({t.n_cells} cells)"
    return f"{t.n_changed} of {t.n_cells} cells changed"


def _cell_rows(t) -> list[list[str]]:
    from pipeline.report.tables import format_number

    return [[c.key, format_number(c.a), format_number(c.b), _signed(c.change), _relative(c.relative)]
            for c in t.cells]


HEAD = ["cell", "A", "B", "change", "relative"]


def format_diff(diff, fmt: str = "terminal", *, all_cells: bool = False) -> str:
    """A MetricsDiff as text: per table a summary line and its cells (A, B, B - A, (B - A) / |A|); an
    added or removed table lists its cells only with `all_cells`."""
    out = [f"A = {diff.rev_a}, B = {diff.rev_b} ({diff.metrics_dir}/)"]
    if not diff.tables:
        out.append("no metrics files at either revision")
    for t in diff.tables:
        rows = _cell_rows(t) if t.status in ("changed", "unchanged") or all_cells else []
        summary = _summary(t, diff.rev_a, diff.rev_b)
        if fmt == "markdown":
            out += ["", f"### {t.name}: {summary}"]
            if rows:
                out += ["", "| " + " | ".join(HEAD) + " |", "|---|---:|---:|---:|---:|"]
                out += [f"| `{r[0]}` | " + " | ".join(r[1:]) + " |" for r in rows]
            continue
        out.append(f"{t.name}: {summary}")
        if rows:
            widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(HEAD)]
            for r in [HEAD, *rows]:
                out.append("  " + "  ".join(v.ljust(w) if i == 0 else v.rjust(w)
                                            for i, (v, w) in enumerate(zip(r, widths, strict=True))).rstrip())
    return "\n".join(out) + "\n"


def cmd_report_diff(args: argparse.Namespace) -> int:
    from pipeline.report.diff import ReportDiffError, diff_metrics

    try:
        diff = diff_metrics(args.rev_a, args.rev_b, metrics_dir=args.metrics_dir, tables=args.table,
                            all_cells=args.all, rtol=args.rtol)
    except ReportDiffError as exc:
        raise CliError(str(exc)) from exc
    sys.stdout.write(format_diff(diff, args.format, all_cells=args.all))
    return EXIT_OK
