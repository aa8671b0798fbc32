"""Atomic file writes: write a temp file beside the target, then rename it into place.

A crash (or Ctrl-C) never leaves half a file under the final name; the temp file is removed.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from pipeline.core.startup import lazy_import

pa = lazy_import("pyarrow")
pq = lazy_import("pyarrow.parquet")  # on first use: `n2c --help` (whose parser imports this) needs no pyarrow
T = TypeVar("T")


def temp_path(path: str | Path, suffix: str = ".tmp") -> Path:
    """A new empty temp file beside `path` (same directory, so os.replace onto `path` is atomic).

    Its name ends in `suffix` (a writer that picks the container by extension, like OpenCV's video
    writer, needs e.g. ``".tmp.mp4"``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    return Path(tmp)


def move_into_place(tmp: str | Path, path: str | Path) -> Path:
    """Move a finished temp file (from `temp_path(path)`) onto `path` (mode 644), as write_atomic does.

    For writers that fill the temp file over several steps, where a `write(tmp)` callback does not fit;
    the caller removes `tmp` if anything fails before this.
    """
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
    return Path(path)


def write_atomic(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Run `write(tmp)` on a temp file beside `path`, then move it onto `path` (mode 644)."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(text: str, path: str | Path) -> Path:
    """Write a UTF-8 text file atomically."""
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_bytes_atomic(data: bytes, path: str | Path) -> Path:
    """Write a binary file atomically."""
    return write_atomic(path, lambda tmp: tmp.write_bytes(data))


def write_table_atomic(table: pa.Table, path: str | Path, *, compression: str = "zstd") -> Path:
    """Write an Arrow table as Parquet atomically."""
    return write_atomic(path, lambda tmp: pq.write_table(table, tmp, compression=compression))


def replace_dir_atomic(path: str | Path, build: Callable[[Path], T]) -> T:
    """Run `build(tmp_dir)` on a new directory beside `path`, then swap it in for `path`.

    A build that fails leaves `path` exactly as it was (git-tracked reports survive a failed stage);
    one that succeeds leaves no file of the old directory behind.
    """
    import shutil

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        result = build(tmp)
        os.chmod(tmp, 0o755)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = path.with_name(f".{path.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if path.exists():
        os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)
    return result


def write_json(obj: Any, path: str | Path) -> Path:
    """Write JSON atomically (temp file, then rename), keys in insertion order, floats as written; numpy
    scalars and paths are written as the numbers and strings they hold."""
    return write_text_atomic(json.dumps(obj, indent=2, default=_json_default) + "\n", path)


def _json_default(o: Any) -> Any:
    import numpy as np  # only for what json cannot write itself

    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
