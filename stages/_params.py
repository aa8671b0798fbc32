"""Shared by the stage scripts: read params.yaml (or the file in $N2C_PARAMS) and resolve repo paths."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import yaml

# Stages run from the repository root with repo-relative paths, so what they record (sources in reports and
# Parquet metadata) is the same on every machine.
os.chdir(Path(__file__).resolve().parents[1])
ROOT = Path(".")


def params() -> dict:
    """The active parameter set (params.yaml; a profile is a complete copy of it, see profiles/)."""
    path = Path(os.environ.get("N2C_PARAMS", "params.yaml"))
    with open(path, encoding="utf-8") as fh:
        return yaml.safe_load(fh)


def _one_line_errors(exc_type, exc, tb) -> None:
    """Bad input (a missing file, a missing channel, an unreadable log) is one clear line, not a traceback.

    Set N2C_DEBUG=1 for the full traceback.
    """
    if issubclass(exc_type, (ValueError, FileNotFoundError, KeyError)) and not os.environ.get("N2C_DEBUG"):
        stage = Path(sys.argv[0]).stem
        print(f"n2c stage {stage} {' '.join(sys.argv[1:])}: error: {exc}", file=sys.stderr)
        return
    sys.__excepthook__(exc_type, exc, tb)


sys.excepthook = _one_line_errors
