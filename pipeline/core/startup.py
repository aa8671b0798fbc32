"""Start-up cost control for n2c's own processes (the CLI, the DVC stages) and lazy imports.

python-can imports asammdf at import time just to offer MF4 (and asammdf pulls in pandas and sympy):
about 0.5 s before the first frame is read; python-can itself costs ~60 ms and cantools imports it only
for ``cantools.tester``. `hide_mf4_until_needed()` arranges that cantools, whenever it is imported, comes
with its tester lazy and that python-can comes without asammdf, so a process that reads no
BLF/ASC/TRC/MF4 file pays for neither (`preload_can_without_mf4()` does that and imports cantools);
`mf4_module()` restores python-can's MF4 support on demand.
It also tunes CPython's garbage collector for a batch process (`tune_gc_for_batch`). Library users who
import `pipeline` are not affected.

The Arrow -> polars helpers that lived here are in `pipeline.core.arrow_capsule` (still importable from this
module by their old names, loaded on first use).

`lazy_import("polars")` is a module object that imports polars on first attribute access (the
scientific-Python SPEC 1 pattern): the candump -> Parquet path (`n2c decode`) is numpy + pyarrow only,
and importing polars would be a third of that whole process on a 2-core machine.
"""

from __future__ import annotations

import atexit
import gc
import importlib
import importlib.machinery
import sys
from types import ModuleType
from typing import Any

_LAZY_TESTER = "cantools.tester"


class _HideAsammdfLoader:
    """Loader wrapper: runs python-can's own loader with `import asammdf` failing (unless already loaded)."""

    def __init__(self, loader: Any) -> None:
        self._loader = loader

    def create_module(self, spec):  # noqa: ANN001
        return self._loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        hide = "asammdf" not in sys.modules
        if hide:
            sys.modules["asammdf"] = None  # type: ignore[assignment]  # makes `import asammdf` raise ImportError
        try:
            self._loader.exec_module(module)
        finally:
            if hide and sys.modules.get("asammdf", 0) is None:
                del sys.modules["asammdf"]

    def __getattr__(self, name: str) -> Any:  # get_resource_reader, is_package, ... of the real loader
        return getattr(self._loader, name)


class _CanWithoutMf4Finder:
    """Meta-path finder for the top-level `can` package only: the real spec with _HideAsammdfLoader."""

    def find_spec(self, name: str, path=None, target=None):  # noqa: ANN001
        if name != "can":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None:
            spec.loader = _HideAsammdfLoader(spec.loader)
        return spec


class _LazyModule(ModuleType):
    """A module imported on first attribute access, then its namespace copied in (no further indirection)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.__dict__["_lazy_target"] = name

    def __getattr__(self, attr: str) -> Any:
        real = importlib.import_module(self.__dict__["_lazy_target"])
        self.__dict__.update({k: v for k, v in real.__dict__.items() if not k.startswith("__")})
        return getattr(real, attr)


def lazy_import(name: str) -> ModuleType:
    """`name` imported on first use: `pl = lazy_import("polars")` costs nothing until `pl.<anything>` is read.

    The real module is in sys.modules from then on, as after a plain import; `from __future__ import
    annotations` keeps annotations such as `pl.DataFrame` from counting as a use.
    """
    if name in sys.modules:
        return sys.modules[name]
    return _LazyModule(name)


class _LazyTester(ModuleType):
    """Stands in for cantools.tester (the only cantools module that imports python-can) until first used."""

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") and name.endswith("__"):
            # probes such as inspect.getmodule's walk over sys.modules (torch does one at import) ask
            # for __file__ and the like: they are not a use of the tester and must not import python-can
            raise AttributeError(name)
        if sys.modules.get(_LAZY_TESTER) is self:
            del sys.modules[_LAZY_TESTER]
        real = importlib.import_module(_LAZY_TESTER)
        self.__dict__.update(real.__dict__)
        parent = sys.modules.get("cantools")
        if parent is not None:
            parent.tester = real  # type: ignore[attr-defined]
        return getattr(real, name)


_GC_GEN0 = 20_000
_gc_tuned = False


def tune_gc_for_batch() -> None:
    """Garbage-collector settings for n2c's own short-lived batch processes (idempotent).

    Importing polars, pyarrow, numpy and cantools creates a few hundred thousand long-lived objects and
    almost no cyclic garbage (numpy arrays are not even tracked): collecting generation 0 every 20 000
    container allocations instead of 700 saves ~140 collections (~20 ms) per run, and skipping the final
    collection at exit (a traversal of every object, ~50 ms; the OS takes the memory back anyway)
    shortens every command by as much. Objects are still freed by reference counting as usual.
    """
    global _gc_tuned
    if _gc_tuned:
        return
    _gc_tuned = True
    g0, g1, g2 = gc.get_threshold()
    if g0:  # 0: collection disabled by the user; leave it so
        gc.set_threshold(max(g0, _GC_GEN0), g1, g2)
    atexit.register(gc.freeze)  # registered before the heavy imports: runs after their exit handlers


def hide_mf4_until_needed() -> bool:
    """Make a later `import cantools` leave its tester (and so python-can) lazy, and any `import can` hide
    asammdf; tune the garbage collector for a batch process (tune_gc_for_batch). Imports nothing itself
    (a decode whose DBC is in the compiled-DBC cache never imports cantools at all).
    Returns False (and changes nothing) if cantools, python-can or asammdf is loaded already."""
    tune_gc_for_batch()
    if "can" in sys.modules or "asammdf" in sys.modules or "cantools" in sys.modules:
        return False
    if not any(isinstance(f, _CanWithoutMf4Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _CanWithoutMf4Finder())
    if not isinstance(sys.modules.get(_LAZY_TESTER), _LazyTester):
        sys.modules[_LAZY_TESTER] = _LazyTester(_LAZY_TESTER)
    return True


def preload_can_without_mf4() -> None:
    """hide_mf4_until_needed(), then import cantools (no-op if cantools, python-can or asammdf is loaded)."""
    if not hide_mf4_until_needed():
        return
    try:
        import cantools  # noqa: F401
    except BaseException:
        if isinstance(sys.modules.get(_LAZY_TESTER), _LazyTester):
            del sys.modules[_LAZY_TESTER]
        raise


def mf4_module() -> ModuleType:
    """python-can's MF4 module with asammdf loaded if it is installed (reloaded after a preload)."""
    import can.io.mf4 as mf4

    if getattr(mf4, "asammdf", None) is None:
        try:
            import asammdf  # noqa: F401
        except ImportError:
            return mf4
        mf4 = importlib.reload(mf4)
    return mf4


_MOVED_TO_ARROW_CAPSULE = frozenset({"arrow_from_numpy", "polars_from_arrow", "polars_from_arrow_table",
                                     "polars_from_numpy"})


def __getattr__(name: str) -> Any:
    """Arrow helpers' old home: `from pipeline.core.startup import polars_from_arrow` works (PEP 562)."""
    if name in _MOVED_TO_ARROW_CAPSULE:
        from pipeline.core import arrow_capsule

        return getattr(arrow_capsule, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
