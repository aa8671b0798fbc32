"""A cache of compiled DBCs: a decode needs neither cantools' import nor its DBC parser once a DBC is known.

Loading a DBC with cantools (the import, then the parse) costs ~0.1 s for the KIA DBC and seconds for
the large public ones; a short `n2c decode` would spend most of its time there. What the decoder needs of
a DBC is small: per message its name, frame id and the compiled MessagePlan (or the reason it cannot be
compiled), plus whether the file loaded strictly and the loader's warnings. That is stored per DBC, keyed
by everything it depends on: the file's bytes, its path (warnings name it), the text encoding, the text
cantools parsed where the DBC dialect normaliser rewrote the file (pipeline.dbc.dialects), the n2c code
that builds plans (the source of plan.py, load.py, dialects.py, ids.py, rules.py and this module) and
the installed cantools release. Any change gives a new key, so an entry is never stale; an unreadable
entry counts as a miss. A DBC that needs no rewrite is keyed as before the normaliser existed (bytes,
path, encoding, code, cantools).

Location: ``$N2C_CACHE_DIR/dbc`` if set (``N2C_CACHE_DIR=`` (empty) turns the cache off), else
``$XDG_CACHE_HOME/n2c/dbc``, else ``~/.cache/n2c/dbc``. Entries are pickles read with an unpickler that
only builds the plan dataclasses and plain containers; they are written atomically (temp file, rename).
"""

from __future__ import annotations

import hashlib
import importlib.util
import io
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

_FORMAT = 1
_PLAN_CLASSES = {"MessagePlan", "SignalPlan", "CodecPlan", "MuxPlan"}


@dataclass(frozen=True)
class CachedDbc:
    """What the decoder needs of one DBC file (see the module docstring)."""

    strict: bool
    warnings: tuple[str, ...]
    # (name, frame_id, is_extended_frame, MessagePlan or None, compile error or None), in cantools' order
    messages: tuple[tuple[str, int, bool, Any, str | None], ...]


def cache_dir() -> Path | None:
    """Where compiled DBCs are kept, or None when the cache is off (N2C_CACHE_DIR set to '')."""
    env = os.environ.get("N2C_CACHE_DIR")
    if env is not None:
        return Path(env) / "dbc" if env.strip() else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "n2c" / "dbc"


_code_fingerprint: str | None = None


def _fingerprint() -> str | None:
    """sha256 of the n2c sources that shape a plan, and the installed cantools release (None: sources not
    readable, e.g. an install without .py files; then nothing is cached)."""
    global _code_fingerprint
    if _code_fingerprint is None:
        h = hashlib.sha256(f"format {_FORMAT}\n".encode())
        here = Path(__file__).resolve().parent
        try:
            for name in ("plan.py", "load.py", "cache.py", "dialects.py", "ids.py", "rules.py"):
                h.update((here / name).read_bytes())
        except OSError:
            return None
        h.update(_cantools_release().encode())
        _code_fingerprint = h.hexdigest()
    return _code_fingerprint


def _cantools_release() -> str:
    """cantools' version from its dist-info directory name (no import of cantools or importlib.metadata)."""
    spec = importlib.util.find_spec("cantools")
    if spec is None or spec.origin is None:
        return "cantools: not installed"
    pkg = Path(spec.origin).resolve().parent
    try:
        infos = sorted(n for n in os.listdir(pkg.parent)
                       if n.startswith("cantools-") and n.endswith(".dist-info"))
    except OSError:
        infos = []
    if infos:
        return f"{pkg} {infos[-1]}"
    # a source checkout: its __init__.py's modification time
    return f"{pkg} {os.stat(spec.origin).st_mtime_ns}"


def cache_key(raw: bytes, path: str, encoding: str | None, normalised: str | None = None) -> str | None:
    """The cache key of a DBC file's contents as loaded from `path` with `encoding` (None: cache off);
    `normalised`: the text cantools parses where the dialect normaliser rewrote the file (else None)."""
    code = _fingerprint()
    if code is None or cache_dir() is None:
        return None
    h = hashlib.sha256(code.encode())
    h.update(f"\n{path}\n{encoding}\n".encode())
    h.update(raw)
    if normalised is not None:
        h.update(b"\n\0normalised\0\n")
        h.update(normalised.encode("utf-8", "surrogatepass"))
    return h.hexdigest()


class _PlanUnpickler(pickle.Unpickler):
    """Builds only the plan dataclasses (and what pickle builds natively: str, int, tuple, dict, ...)."""

    def find_class(self, module: str, name: str) -> Any:
        if module == "pipeline.dbc.plan" and name in _PLAN_CLASSES:
            return super().find_class(module, name)
        if module == __name__ and name == "CachedDbc":
            return CachedDbc
        raise pickle.UnpicklingError(f"{module}.{name} is not allowed in a compiled-DBC cache entry")


def load(key: str) -> CachedDbc | None:
    """The cached entry for `key`, or None (cache off, no entry, or an entry that does not read back)."""
    root = cache_dir()
    if root is None:
        return None
    try:
        raw = (root / f"{key}.pickle").read_bytes()
        entry = _PlanUnpickler(io.BytesIO(raw)).load()
    except Exception:  # noqa: BLE001 - missing, truncated or foreign: recompile
        return None
    return entry if isinstance(entry, CachedDbc) else None


def store(key: str, entry: CachedDbc) -> bool:
    """Write an entry atomically; False (nothing written) if the cache is off or its directory unwritable."""
    root = cache_dir()
    if root is None:
        return False
    try:
        from pipeline.core.atomic import write_bytes_atomic

        write_bytes_atomic(pickle.dumps(entry, protocol=pickle.HIGHEST_PROTOCOL), root / f"{key}.pickle")
    except OSError:
        return False
    return True
