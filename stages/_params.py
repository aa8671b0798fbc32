"""Shared by the stage scripts: read params.yaml (or the file in $N2C_PARAMS) and resolve repo paths."""

from __future__ import annotations

import os
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def params() -> dict:
    """The active parameter set (params.yaml; a profile is a complete copy of it, see profiles/)."""
    path = Path(os.environ.get("N2C_PARAMS", ROOT / "params.yaml"))
    with open(path, encoding="utf-8") as fh:
        return yaml.safe_load(fh)
