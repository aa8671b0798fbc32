"""`n2c`: the command line, a thin shell over the library (decode, inspect, vehicle check, query, simulate)."""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path

EXIT_OK = 0
EXIT_USAGE = 2


class CliError(Exception):
    """An error the user can fix (unreadable input, bad DBC): printed as one line, exit 2."""


def _fmt_int(n: int) -> str:
    return f"{n:,}"


class _NoBar:
    """What _progress gives when no bar is shown (short inputs, --quiet): tqdm is not even imported."""

    def update(self, n: int = 1) -> None:
        pass

    def set_description(self, desc: str) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int | None, desc: str, enabled: bool):
    """A tqdm bar on stderr for long work (disabled for short inputs or when asked)."""
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, leave=False)


def _check_inputs(paths: list[str]) -> list[Path]:
    missing = [p for p in paths if not Path(p).exists()]
    if missing:
        raise CliError(f"{missing[0]}: no such file")
    return [Path(p) for p in paths]


def _frame_errors():
    from pipeline.frames.schema import FrameReadError

    return (FrameReadError, OSError, ValueError)


def _load_dbcs(specs: list[str]):
    from pipeline.dbc import DbcError, load_dbcs

    try:
        return load_dbcs(specs)
    except (DbcError, OSError) as exc:
        raise CliError(str(exc)) from exc


def _print_reports(reports) -> None:
    for rep in reports:
        for note in rep.notes:
            print(f"note: {rep.source}: {note}", file=sys.stderr)
        if rep.bad:
            shown = ", ".join(str(n) for n in rep.bad_lines[:10])
            more = " ..." if rep.bad > 10 else ""
            print(f"warning: {rep.source}: skipped {rep.bad} unparsable line(s): {shown}{more}", file=sys.stderr)
            for ex in rep.bad_examples:
                print(f"    | {ex}", file=sys.stderr)


def cmd_decode(args: argparse.Namespace) -> int:
    from pipeline.decode_files import decode_files

    paths = _check_inputs(args.inputs)
    big = sum(p.stat().st_size for p in paths) > 64 * 2**20
    dbcs = _load_dbcs(args.dbc)
    for w in dbcs.warnings:
        print(f"warning: {w}", file=sys.stderr)
    bar = _progress(None, "decode", enabled=big and not args.quiet)

    def step(name: str) -> None:
        if name != "read":
            bar.update(1)
        bar.set_description(name)

    try:
        out = decode_files(paths, dbcs, Path(args.out), fmt=args.format, period_s=args.period, tz=args.tz,
                           j1939=args.j1939, progress=step, chunk_frames=args.chunk_frames)
    except _frame_errors() as exc:
        raise CliError(str(exc)) from exc
    bar.update(1)
    bar.close()
    _print_reports(out.reports)
    s, bad = out.summary, sum(r.bad for r in out.reports)
    print(
        f"frames read {_fmt_int(out.frames)}, decoded {_fmt_int(s['decoded'])} into "
        f"{s['messages']} message(s), unknown IDs {s['unknown_ids']} ({_fmt_int(s['unknown_frames'])} frames), "
        f"short/DLC mismatch {_fmt_int(s['short_frames'])}/{_fmt_int(s['dlc_mismatch_frames'])}, "
        f"bad lines {_fmt_int(bad)} -> {args.out}/"
    )
    return EXIT_OK


def cmd_inspect(args: argparse.Namespace) -> int:
    from pipeline.inspect import format_stats, frame_stats

    names = None
    if args.dbc:
        dbcs = _load_dbcs(args.dbc)
        names = dbcs.names_for
    from pipeline.decode_files import read_inputs

    try:
        frames, reports = read_inputs(_check_inputs([args.input]), fmt=args.format, period_s=args.period, tz=args.tz)
    except _frame_errors() as exc:
        raise CliError(str(exc)) from exc
    _print_reports(reports)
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
        f"\n{_fmt_int(len(frames))} frames on {frames['bus'].n_unique()} bus(es), {len(stats)} IDs, "
        f"{span:.3f} s; remote {rep.remote}, error frames {rep.error_frames}, bad lines {rep.bad}"
    )
    return EXIT_OK


def cmd_vehicle_check(args: argparse.Namespace) -> int:
    from pipeline.vehicles import vehicle_check_main

    return vehicle_check_main(args.map)


def cmd_query(args: argparse.Namespace) -> int:
    from pipeline.query import query_main

    return query_main(args)


def cmd_profile_apply(args: argparse.Namespace) -> int:
    from pipeline.profiles import apply_profile

    try:
        merged = apply_profile(Path(args.params), Path(args.profiles) / f"{args.name}.yaml")
    except (FileNotFoundError, ValueError) as exc:
        raise CliError(str(exc)) from exc
    print(f"{args.params}: profile {merged['profile']} applied; `dvc repro` to rebuild, "
          f"`git checkout {args.params}` to return to smoke")
    return EXIT_OK


EXAMPLES = {
    "decode": """
        example:
          n2c decode --dbc dbc/kia_soul_ev/kia_soul_ev.dbc data/raw/kia/train_01/can.log --out /tmp/decoded
          n2c decode --dbc can0=dbc/kia_soul_ev/kia_soul_ev.dbc --dbc can1=dbc/other.dbc drive.blf --out out/
        """,
    "inspect": """
        example:
          n2c inspect data/raw/kia/train_01/can.log --dbc dbc/kia_soul_ev/kia_soul_ev.dbc
        """,
    "query": """
        examples:
          n2c query "SELECT drive, count(*) AS rows, avg(speed_mps) AS mean_speed FROM timeline GROUP BY drive"
          n2c query --dataset decoded "SELECT drive, max(CYL_PRES) FROM ESP12 GROUP BY drive" --format csv
          n2c query --dataset windows "SELECT drive, count(*) FROM train GROUP BY drive"
          n2c query --schema
        """,
    "profile": """
        example:
          n2c profile apply paper     # params.yaml <- smoke merged with profiles/paper.yaml
        """,
    "vehicle": """
        example:
          n2c vehicle check dbc/kia_soul_ev/vehicle.yaml
        """,
}


def _add_input_options(p: argparse.ArgumentParser) -> None:
    from pipeline.frames.read import FORMATS

    p.add_argument("--format", default="auto", choices=FORMATS, help="input format (default: by extension/content)")
    p.add_argument(
        "--period", type=float, default=None, metavar="S",
        help="frame period in seconds for candump console output without timestamps",
    )
    p.add_argument("--tz", default="UTC", help="time zone of wall-clock timestamps (candump -tA); default UTC")


def build_parser() -> argparse.ArgumentParser:
    """The whole command tree; `n2c --help` lists every subcommand."""
    parser = argparse.ArgumentParser(
        prog="n2c",
        description="n2c: raw drive recordings (CAN, MCAP, video) -> versioned Parquet datasets -> "
        "behavioural-cloning controllers. Every stage is also a DVC stage: run `dvc repro`.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(name: str, help_: str) -> argparse.ArgumentParser:
        return sub.add_parser(
            name, help=help_, description=help_,
            epilog=textwrap.dedent(EXAMPLES.get(name, "")), formatter_class=argparse.RawDescriptionHelpFormatter,
        )

    p = add("decode", "decode CAN logs with DBC files into one Parquet file per message")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="candump/ASC/BLF/TRC/MF4/GVRET/MCAP files (.gz ok)")
    p.add_argument("--dbc", action="append", required=True, metavar="[BUS=]FILE",
                   help="DBC for all buses, or BUS=FILE per bus; repeatable")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory: DIR/<MESSAGE>.parquet")
    p.add_argument("--j1939", action="store_true", help="match messages by J1939 PGN")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--chunk-frames", type=int, default=5_000_000, metavar="N",
                   help="decode candump logs N frames at a time (memory grows with N, not the file)")
    _add_input_options(p)
    p.set_defaults(func=cmd_decode)

    p = add("inspect", "per bus and ID: frames, rate, jitter, DLCs, message name, first/last time")
    p.add_argument("input", metavar="INPUT")
    p.add_argument("--dbc", action="append", default=[], metavar="[BUS=]FILE", help="name the IDs with a DBC")
    _add_input_options(p)
    p.set_defaults(func=cmd_inspect)

    p = add("query", "SQL (DuckDB) over the hive-partitioned Parquet datasets: timeline, decoded, windows")
    from pipeline.query import add_query_arguments

    add_query_arguments(p)
    p.set_defaults(func=cmd_query)

    p = add("profile", "parameter profiles (profiles/<name>.yaml over params.yaml)")
    psub = p.add_subparsers(dest="profile_command", metavar="ACTION", required=True)
    c = psub.add_parser("apply", help="write params.yaml = params.yaml merged with a profile",
                        epilog=textwrap.dedent(EXAMPLES["profile"]), formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("name", help="profile name, e.g. paper")
    c.add_argument("--params", default="params.yaml", help="parameter file to rewrite")
    c.add_argument("--profiles", default="profiles", help="directory of profile files")
    c.set_defaults(func=cmd_profile_apply)

    p = add("vehicle", "vehicle signal maps (dbc/<vehicle>.yaml)")
    vsub = p.add_subparsers(dest="vehicle_command", metavar="ACTION", required=True)
    c = vsub.add_parser("check", help="validate a signal map against its DBC",
                        epilog=textwrap.dedent(EXAMPLES["vehicle"]), formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("map", metavar="MAP.yaml")
    c.set_defaults(func=cmd_vehicle_check)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `n2c` console script."""
    from pipeline._startup import hide_mf4_until_needed

    hide_mf4_until_needed()  # MF4 support is restored on demand (pipeline._startup.mf4_module)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return args.func(args)
    except CliError as exc:
        print(f"n2c {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
