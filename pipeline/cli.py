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
    for w in out.warnings:  # where the DBCs and the log do not fit (decode_files.fit_warnings)
        print(f"warning: {w}", file=sys.stderr)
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
    if args.dbc:  # where the DBCs and the log do not fit, below the table
        from pipeline.inspect import dbc_fit_warnings

        for w in dbc_fit_warnings(frames, dbcs, source=args.input):
            print(f"warning: {w}")
    return EXIT_OK


def cmd_vehicle_check(args: argparse.Namespace) -> int:
    from pipeline.vehicles import vehicle_check_main

    return vehicle_check_main(args.map)


def cmd_query(args: argparse.Namespace) -> int:
    from pipeline.query import query_main

    return query_main(args)


def cmd_profile_apply(args: argparse.Namespace) -> int:
    from pipeline.profiles import SMOKE, apply_profile, current_profile

    try:
        was = current_profile(args.params) if Path(args.params).is_file() else SMOKE
        merged = apply_profile(Path(args.params), Path(args.profiles) / f"{args.name}.yaml")
    except (FileNotFoundError, ValueError) as exc:
        raise CliError(str(exc)) from exc
    print(f"{args.params}: profile {merged['profile']} applied over the smoke defaults (was {was}); "
          f"`dvc repro` to rebuild, `n2c profile apply {SMOKE}` to return to the default")
    return EXIT_OK


def cmd_profile_list(args: argparse.Namespace) -> int:
    from pipeline.profiles import current_profile, list_profiles

    profiles = list_profiles(args.profiles)
    if not profiles:
        raise CliError(f"{args.profiles}/: no profiles (<name>.yaml)")
    try:
        current = current_profile(args.params) if Path(args.params).is_file() else None
    except (OSError, ValueError) as exc:
        raise CliError(f"{args.params}: {exc}") from exc
    width = max(len(name) for name, _ in profiles)
    for name, description in profiles:
        print(f"{'*' if name == current else ' '} {name:<{width}}  {description}".rstrip())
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
          n2c query "SELECT dataset, drive, count(*) AS rows, avg(speed_mps) AS mean_speed FROM timeline GROUP BY dataset, drive ORDER BY ALL"
          n2c query --dataset decoded "SELECT dataset, drive, max(CYL_PRES) FROM ESP12 GROUP BY dataset, drive" --format csv
          n2c query --dataset windows "SELECT dataset, drive, count(*) FROM train GROUP BY dataset, drive"
          n2c query --schema
        """,
    "profile": """
        examples:
          n2c profile list            # the profiles in profiles/, * marks the one params.yaml holds
          n2c profile apply paper     # params.yaml <- smoke defaults merged with profiles/paper.yaml (comments kept)
          n2c profile apply tiny      # undoes paper's keys first (from profiles/smoke.yaml): profiles never stack
          n2c profile apply smoke     # back to the default
        """,
    "vehicle": """
        example:
          n2c vehicle check dbc/kia_soul_ev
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


def n2c_version() -> str:
    """The installed n2c's version (importlib.metadata), else the version in the checkout's pyproject.toml."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("n2c")
    except PackageNotFoundError:
        import tomllib

        try:
            with open(Path(__file__).resolve().parents[1] / "pyproject.toml", "rb") as fh:
                return str(tomllib.load(fh)["project"]["version"])
        except (OSError, KeyError, tomllib.TOMLDecodeError):
            return "unknown"


class _VersionAction(argparse.Action):
    """`--version`: looks the version up only when asked (importlib.metadata would slow every `n2c --help`)."""

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"n2c {n2c_version()}")
        parser.exit(EXIT_OK)


def build_parser() -> argparse.ArgumentParser:
    """The whole command tree; `n2c --help` lists every subcommand."""
    parser = argparse.ArgumentParser(
        prog="n2c",
        description="n2c: raw drive recordings (CAN, MCAP, video) -> versioned Parquet datasets -> "
        "behavioural-cloning controllers. Every stage is also a DVC stage: run `dvc repro`.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action=_VersionAction, nargs=0, help="print `n2c <version>` and exit")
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
    c = psub.add_parser("apply", help="rewrite params.yaml in place (comments kept) as the smoke defaults "
                        "merged with a profile", epilog=textwrap.dedent(EXAMPLES["profile"]),
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("name", help="profile name, e.g. paper (`n2c profile list` shows them)")
    c.add_argument("--params", default="params.yaml", help="parameter file to rewrite")
    c.add_argument("--profiles", default="profiles", help="directory of profile files")
    c.set_defaults(func=cmd_profile_apply)
    c = psub.add_parser("list", help="the profiles, with their descriptions; * marks the one params.yaml holds",
                        epilog=textwrap.dedent(EXAMPLES["profile"]), formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("--params", default="params.yaml", help="parameter file whose `profile:` is marked")
    c.add_argument("--profiles", default="profiles", help="directory of profile files")
    c.set_defaults(func=cmd_profile_list)

    p = add("vehicle", "vehicle folders dbc/<vehicle>/: the signal map (vehicle.yaml) and its DBC(s)")
    vsub = p.add_subparsers(dest="vehicle_command", metavar="ACTION", required=True)
    c = vsub.add_parser("check", help="validate a signal map against its DBC",
                        epilog=textwrap.dedent(EXAMPLES["vehicle"]), formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("map", metavar="VEHICLE", help="vehicle folder dbc/<vehicle>/ or its vehicle.yaml")
    c.set_defaults(func=cmd_vehicle_check)

    from pipeline.dataset_cli import add_subparsers as add_dataset_commands

    add_dataset_commands(sub, add)
    from pipeline.dbc_cli import add_subparsers as add_dbc_commands
    add_dbc_commands(sub, add)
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
    from pipeline.dataset_config import DatasetError

    try:
        return args.func(args)
    except (CliError, DatasetError) as exc:
        print(f"n2c {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
