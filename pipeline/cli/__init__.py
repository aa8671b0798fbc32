"""`n2c`: the command line, a thin shell over the library. One module per command, each with
`add_subparser(sub, add)` (`add_subparsers` where it defines two) and its `cmd_*` functions:

  decode    pipeline/cli/decode.py    CAN logs + DBCs -> one Parquet file per message
  inspect   pipeline/cli/inspect.py   per bus and ID: frames, rate, jitter, DLCs, message name
  query     pipeline/cli/query.py     SQL (DuckDB) over the Parquet datasets: timeline, decoded, windows,
                                      predictions
  profile   pipeline/cli/profile.py   parameter profiles: apply, list
  vehicle   pipeline/cli/vehicle.py   vehicle folders: check a signal map against its DBC(s)
  dataset   pipeline/cli/dataset.py   datasets in params.yaml: add, list, sync
  drive     pipeline/cli/dataset.py   drives of a dataset: add
  dbc       pipeline/cli/dbc.py       DBC files as n2c loads them: check, show
  models    pipeline/cli/models.py    trained model files: list (the models table), show
  report    pipeline/cli/report.py    the metrics tables (reports/metrics): show, diff two git revisions
  score     pipeline/cli/score.py     RMSE and MAE of a steering prediction (Udacity challenge 2 CSV)
  udacity   pipeline/cli/udacity.py   Udacity ROS 1 bags: export the bagdump layout, write bags from one
  fleet     pipeline/cli/fleet.py     per-drive stages on an engine (local, Ray): repro, plan; status (layers)

What they share (exit codes, CliError, input options, the progress bar) is pipeline/cli/common.py. A user
error is one line `n2c <command>: error: <message>` on stderr and exit 2, printed here by main(). No
command module imports a heavy library (numpy, pyarrow, polars, cantools) before its command runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.cli import (
    dataset,
    dbc,
    decode,
    fleet,
    inspect,
    models,
    profile,
    query,
    report,
    score,
    udacity,
    vehicle,
)
from pipeline.cli.common import EXIT_OK, EXIT_USAGE, HELP_FORMAT, CliError

__all__ = ["EXIT_OK", "EXIT_USAGE", "CliError", "build_parser", "main", "n2c_version"]


def n2c_version() -> str:
    """The installed n2c's version (importlib.metadata), else the version in the checkout's pyproject.toml."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("n2c")
    except PackageNotFoundError:
        import tomllib

        try:
            with open(Path(__file__).resolve().parents[2] / "pyproject.toml", "rb") as fh:
                return str(tomllib.load(fh)["project"]["version"])
        except (OSError, KeyError, tomllib.TOMLDecodeError):
            return "unknown"


class _VersionAction(argparse.Action):
    """`--version`: looks the version up only when asked (importlib.metadata would slow every
    `n2c --help`)."""

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"n2c {n2c_version()}")
        parser.exit(EXIT_OK)


def build_parser() -> argparse.ArgumentParser:
    """The whole command tree; `n2c --help` lists every subcommand."""
    parser = argparse.ArgumentParser(
        prog="n2c",
        description="n2c: raw drive recordings (CAN, MCAP, video) -> versioned Parquet datasets -> "
        "behavioural-cloning controllers. Every stage is also a DVC stage: run `dvc repro`.",
        formatter_class=HELP_FORMAT,
    )
    parser.add_argument("--version", action=_VersionAction, nargs=0, help="print `n2c <version>` and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(name: str, help_: str, epilog: str = "") -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help_, description=help_, epilog=epilog, formatter_class=HELP_FORMAT)

    decode.add_subparser(sub, add)
    inspect.add_subparser(sub, add)
    query.add_subparser(sub, add)
    profile.add_subparser(sub, add)
    vehicle.add_subparser(sub, add)
    dataset.add_subparsers(sub, add)  # `dataset` and `drive`
    dbc.add_subparser(sub, add)
    models.add_subparser(sub, add)
    report.add_subparser(sub, add)
    score.add_subparser(sub, add)
    udacity.add_subparser(sub, add)
    fleet.add_subparser(sub, add)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `n2c` console script."""
    from pipeline.core.startup import hide_mf4_until_needed

    hide_mf4_until_needed()  # MF4 support is restored on demand (pipeline.core.startup.mf4_module)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    from pipeline.project.dataset_config import DatasetError

    try:
        return args.func(args)
    except (CliError, DatasetError) as exc:
        print(f"n2c {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130
