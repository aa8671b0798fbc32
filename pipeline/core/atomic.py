"""Atomic file writes: write a temp file beside the target, then rename it into place.

A crash (or Ctrl-C) never leaves half a file under the final name; the temp file is removed. A process
killed outright (SIGKILL, OOM killer, power loss) cannot remove its temp file or folder: the next
successful write of the same output removes that debris (`remove_debris`).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from pipeline.core.startup import lazy_import

pa = lazy_import("pyarrow")
pq = lazy_import("pyarrow.parquet")  # on first use: `n2c --help` (whose parser imports this) needs no pyarrow
T = TypeVar("T")

_RANDOM = "[a-z0-9_]{8}"  # the random part tempfile.mkstemp / mkdtemp put between prefix and suffix
# temp file or folder (absolute path) -> its mtime (ns) when made: when its write began, on the clock of
# the file system it is on (the one debris mtimes are compared with)
_STARTED: dict[str, int] = {}


def _key(tmp: str | os.PathLike[str]) -> str:
    return os.path.abspath(os.fspath(tmp))


def temp_path(path: str | Path, suffix: str = ".tmp") -> Path:
    """A new empty temp file beside `path` (same directory, so os.replace onto `path` is atomic).

    Its name ends in `suffix` (a writer that picks the container by extension, like OpenCV's video
    writer, needs e.g. ``".tmp.mp4"``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        _STARTED[_key(tmp)] = os.fstat(fd).st_mtime_ns
    finally:
        os.close(fd)
    return Path(tmp)


def remove_debris(path: str | Path, suffix: str = ".tmp", *, before_ns: int) -> list[Path]:
    """Remove what killed writes of `path` left beside it; returns what was removed.

    Debris is a temp file or folder named as temp_path and replace_dir_atomic name theirs,
    ``.<name>.<8 random characters><suffix>`` (replace_dir_atomic's ``.<name>.old`` it removes itself).
    The rule that spares a writer of the same output still at work: only entries last modified before
    `before_ns` (the mtime our own temp had when it was made) go, and callers run this only after their
    own rename succeeded. A rival writer idle for the whole of our write loses its temp, and its own
    rename then fails loudly (FileNotFoundError); no output is ever half-written. File-system time moves
    in ticks (ms, or seconds on some file systems): debris from the tick our write began in stays, for
    the next write.
    """
    path = Path(path)
    prefix = f".{path.name}."
    debris = re.compile(re.escape(prefix) + _RANDOM + re.escape(suffix))
    removed: list[Path] = []
    try:
        names = [n for n in os.listdir(path.parent) if n.startswith(prefix)]  # cheap in a full folder
    except OSError:
        return removed
    for name in names:
        if not debris.fullmatch(name):
            continue
        entry = path.parent / name
        try:
            info = entry.lstat()
            if info.st_mtime_ns >= before_ns:
                continue  # made or written since our write began: maybe a live writer's
            if stat.S_ISDIR(info.st_mode):
                shutil.rmtree(entry)
            else:
                entry.unlink()
        except FileNotFoundError:
            continue  # removed meanwhile (its writer renamed it, or another cleanup got there first)
        except OSError:
            continue  # not ours to remove (permissions): leave it, the write itself succeeded
        removed.append(entry)
    return removed


def _finished(tmp: str | os.PathLike[str], path: Path) -> None:
    """After `tmp` was renamed onto `path`: remove the debris of earlier killed writes of `path`."""
    started = _STARTED.pop(_key(tmp), None)
    name = Path(tmp).name
    prefix = f".{path.name}."
    if started is None or not name.startswith(prefix):
        return  # not made by temp_path / replace_dir_atomic here: nothing says when the write began
    remove_debris(path, name[len(prefix) + 8:], before_ns=started)


def move_into_place(tmp: str | Path, path: str | Path) -> Path:
    """Move a finished temp file (from `temp_path(path)`) onto `path` (mode 644), as write_atomic does.

    For writers that fill the temp file over several steps, where a `write(tmp)` callback does not fit;
    the caller removes `tmp` if anything fails before this. Once moved, the debris of earlier killed
    writes of `path` is removed (remove_debris).
    """
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
    _finished(tmp, Path(path))
    return Path(path)


def write_atomic(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Run `write(tmp)` on a temp file beside `path`, then move it onto `path` (mode 644).

    Once moved, the debris of earlier killed writes of `path` is removed (remove_debris)."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        _STARTED.pop(_key(tmp), None)
        tmp.unlink(missing_ok=True)
        raise
    _finished(tmp, path)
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
    one that succeeds leaves no file of the old directory behind, nor the temp folders of earlier
    killed builds of `path` (remove_debris; a killed swap's ``.<name>.old`` is removed before the swap).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    started = tmp.stat().st_mtime_ns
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
    remove_debris(path, ".tmp", before_ns=started)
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
