"""What the `n2c` command modules share: exit codes, the user-error class, input checks, the progress bar.

One convention for every command: an error the user can fix is raised as CliError (or the library's
DatasetError) and printed by `pipeline.cli.main` as one line `n2c <command>: error: <message>` on stderr,
exit 2. Nothing heavy is imported here at import time (`n2c --help` loads no numpy, pyarrow, polars or
cantools): each helper imports what it needs when it runs.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path

EXIT_OK = 0
EXIT_USAGE = 2
HELP_FORMAT = argparse.RawDescriptionHelpFormatter


class CliError(Exception):
    """An error the user can fix (unreadable input, bad DBC): printed as one line, exit 2."""


def examples(text: str) -> str:
    """An epilog of examples, written indented in the source."""
    return textwrap.dedent(text)


def fmt_int(n: int) -> str:
    return f"{n:,}"


class _NoBar:
    """What progress gives when no bar is shown (short inputs, --quiet): tqdm is not even imported."""

    def update(self, n: int = 1) -> None:
        pass

    def set_description(self, desc: str) -> None:
        pass

    def close(self) -> None:
        pass


def progress(total: int | None, desc: str, enabled: bool):
    """A tqdm bar on stderr for long work (disabled for short inputs or when asked)."""
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, leave=False)


def check_inputs(paths: list[str]) -> list[Path]:
    missing = [p for p in paths if not Path(p).exists()]
    if missing:
        raise CliError(f"{missing[0]}: no such file")
    return [Path(p) for p in paths]


def frame_errors():
    """The exceptions of reading a log that are the input's fault (shown as one line, exit 2)."""
    from pipeline.frames.schema import FrameReadError

    return (FrameReadError, OSError, ValueError)


def load_dbcs(specs: list[str]):
    from pipeline.dbc import DbcError
    from pipeline.dbc import load_dbcs as load

    try:
        return load(specs)
    except (DbcError, OSError) as exc:
        raise CliError(str(exc)) from exc


def print_reports(reports) -> None:
    """The readers' notes and skipped lines, per input, on stderr."""
    for rep in reports:
        for note in rep.notes:
            print(f"note: {rep.source}: {note}", file=sys.stderr)
        if rep.bad:
            shown = ", ".join(str(n) for n in rep.bad_lines[:10])
            more = " ..." if rep.bad > 10 else ""
            print(f"warning: {rep.source}: skipped {rep.bad} unparsable line(s): {shown}{more}",
                  file=sys.stderr)
            for ex in rep.bad_examples:
                print(f"    | {ex}", file=sys.stderr)


def add_input_options(p: argparse.ArgumentParser) -> None:
    """--format, --period, --tz: how a log is read (decode, inspect)."""
    from pipeline.frames.read import FORMATS

    p.add_argument("--format", default="auto", choices=FORMATS,
                   help="input format (default: by extension/content)")
    p.add_argument(
        "--period", type=float, default=None, metavar="S",
        help="frame period in seconds for candump console output without timestamps",
    )
    p.add_argument("--tz", default="UTC",
                   help="time zone of wall-clock timestamps (candump -tA); default UTC")
