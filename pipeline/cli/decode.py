"""`n2c decode`: CAN logs and DBC files -> one Parquet file per message."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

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
    progress,
)

EXAMPLES = """
example:
  n2c decode --dbc dbc/kia_soul_ev/kia_soul_ev.dbc data/raw/kia/train_01/can.log --out /tmp/decoded
  n2c decode --dbc can0=dbc/kia_soul_ev/kia_soul_ev.dbc --dbc can1=dbc/other.dbc drive.blf --out out/
"""


def add_subparser(sub, add) -> None:
    """The `decode` command, on the top-level parser's subparsers (`add` makes a command)."""
    p = add("decode", "decode CAN logs with DBC files into one Parquet file per message", examples(EXAMPLES))
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="candump/ASC/BLF/TRC/MF4/GVRET/MCAP files (.gz ok)")
    p.add_argument("--dbc", action="append", required=True, metavar="[BUS=]FILE",
                   help="DBC for all buses, or BUS=FILE per bus; repeatable")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory: DIR/<MESSAGE>.parquet")
    p.add_argument("--j1939", action="store_true", help="match messages by J1939 PGN")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--chunk-frames", type=int, default=500_000, metavar="N",  # ingest's DEFAULT_CHUNK_FRAMES
                   help="decode candump logs N frames at a time (memory grows with N, not the file; the "
                   "output is the same bytes for any N)")
    add_input_options(p)
    p.set_defaults(func=cmd_decode)


def cmd_decode(args: argparse.Namespace) -> int:
    from pipeline.ingest.decode_files import decode_files

    paths = check_inputs(args.inputs)
    big = sum(p.stat().st_size for p in paths) > 64 * 2**20
    dbcs = load_dbcs(args.dbc)
    for w in dbcs.warnings:
        print(f"warning: {w}", file=sys.stderr)
    bar = progress(None, "decode", enabled=big and not args.quiet)

    def step(name: str) -> None:
        if name != "read":
            bar.update(1)
        bar.set_description(name)

    try:
        out = decode_files(paths, dbcs, Path(args.out), fmt=args.format, period_s=args.period, tz=args.tz,
                           j1939=args.j1939, progress=step, chunk_frames=args.chunk_frames)
    except frame_errors() as exc:
        raise CliError(str(exc)) from exc
    bar.update(1)
    bar.close()
    print_reports(out.reports)
    for w in out.warnings:  # where the DBCs and the log do not fit (decode_files.fit_warnings)
        print(f"warning: {w}", file=sys.stderr)
    s, bad = out.summary, sum(r.bad for r in out.reports)
    print(
        f"frames read {fmt_int(out.frames)}, decoded {fmt_int(s['decoded'])} into "
        f"{s['messages']} message(s), unknown IDs {s['unknown_ids']} "
        f"({fmt_int(s['unknown_frames'])} frames), "
        f"short/DLC mismatch {fmt_int(s['short_frames'])}/{fmt_int(s['dlc_mismatch_frames'])}, "
        f"bad lines {fmt_int(bad)} -> {args.out}/"
    )
    return EXIT_OK
