"""`n2c inspect`: per bus and ID of a CAN log, frames, rate, jitter, DLCs, message name, first/last time."""

from __future__ import annotations

import argparse

from pipeline.cli.common import (
    EXIT_OK,
    CliError,
    add_input_options,
    check_inputs,
    examples,
    fmt_int,
    frame_errors,
    load_dbcs,
    print_reports,
)

EXAMPLES = """
example:
  n2c inspect data/raw/kia/train_01/can.log --dbc dbc/kia_soul_ev/kia_soul_ev.dbc
"""


def add_subparser(sub, add) -> None:
    """The `inspect` command, on the top-level parser's subparsers (`add` makes a command)."""
    p = add("inspect", "per bus and ID: frames, rate, jitter, DLCs, message name, first/last time",
            examples(EXAMPLES))
    p.add_argument("input", metavar="INPUT")
    p.add_argument("--dbc", action="append", default=[], metavar="[BUS=]FILE", help="name the IDs with a DBC")
    add_input_options(p)
    p.set_defaults(func=cmd_inspect)


def cmd_inspect(args: argparse.Namespace) -> int:
    from pipeline.ingest.inspect import format_stats, frame_stats

    names = None
    if args.dbc:
        dbcs = load_dbcs(args.dbc)
        names = dbcs.names_for
    from pipeline.ingest.decode_files import read_inputs

    try:
        frames, reports = read_inputs(check_inputs([args.input]), fmt=args.format, period_s=args.period,
                                      tz=args.tz)
    except frame_errors() as exc:
        raise CliError(str(exc)) from exc
    print_reports(reports)
    if len(frames) == 0:
        print(f"{args.input}: no data frames")
        return EXIT_OK
    keys = frames.select("bus", "id").unique()
    lookup = names(keys) if names else None
    stats = frame_stats(frames, lookup)
    print(format_stats(stats))
    rep = reports[0]
    span = (frames["t_ns"].max() - frames["t_ns"].min()) / 1e9
    print(
        f"\n{fmt_int(len(frames))} frames on {frames['bus'].n_unique()} bus(es), {len(stats)} IDs, "
        f"{span:.3f} s; remote {rep.remote}, error frames {rep.error_frames}, bad lines {rep.bad}"
    )
    if args.dbc:  # where the DBCs and the log do not fit, below the table
        from pipeline.ingest.inspect import dbc_fit_warnings

        for w in dbc_fit_warnings(frames, dbcs, source=args.input):
            print(f"warning: {w}")
    return EXIT_OK
