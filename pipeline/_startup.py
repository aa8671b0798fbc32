"""Start-up cost control for n2c's own processes (the CLI, the DVC stages), and import-light Arrow -> polars.

python-can imports asammdf at import time just to offer MF4 (and asammdf pulls in pandas and sympy):
about 0.5 s before the first frame is read; python-can itself costs ~60 ms and cantools imports it only
for ``cantools.tester``. `hide_mf4_until_needed()` arranges that cantools, whenever it is imported, comes
with its tester lazy and that python-can comes without asammdf, so a process that reads no
BLF/ASC/TRC/MF4 file pays for neither (`preload_can_without_mf4()` does that and imports cantools);
`mf4_module()` restores python-can's MF4 support on demand.
It also tunes CPython's garbage collector for a batch process (`tune_gc_for_batch`). Library users who
import `pipeline` are not affected.

`polars_from_arrow` / `polars_from_numpy` hand Arrow buffers to polars through the Arrow C data
interface, zero-copy: `pl.from_arrow` would import pyarrow.compute, `pl.Series(ndarray)` numpy.ma, and
`pa.array(ndarray)` pandas (~0.25 s together), none of which a decode needs.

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
    """A module imported on its first attribute access; then its namespace is copied in (no further indirection)."""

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


# ----------------------------------------------------------------------------- Arrow buffers -> polars


class _ArrowCapsule:
    """Exposes a pyarrow array through the Arrow PyCapsule protocol only (so polars skips its pyarrow path)."""

    __slots__ = ("_array",)

    def __init__(self, array: Any) -> None:
        self._array = array

    def __arrow_c_array__(self, requested_schema: Any = None) -> Any:
        return self._array.__arrow_c_array__(requested_schema)


def polars_from_arrow(array: Any, name: str = "") -> Any:
    """A polars Series over a pyarrow Array, zero-copy via the C data interface (no pyarrow.compute import)."""
    import polars as pl

    return pl.Series(name, _ArrowCapsule(array)).alias(name)


_ARROW_TYPES = {"int64": "int64", "uint64": "uint64", "float64": "float64", "int32": "int32", "uint32": "uint32",
                "uint8": "uint8", "int8": "int8", "uint16": "uint16", "int16": "int16", "float32": "float32"}


def arrow_from_numpy(values: Any, valid: Any = None) -> Any:
    """A pyarrow Array over a 1-d numeric or bool numpy array (zero-copy except bools), null where ~valid."""
    import numpy as np
    import pyarrow as pa

    n = int(values.shape[0])
    validity, nulls = None, 0
    if valid is not None:
        nulls = n - int(np.count_nonzero(valid))
        if nulls:
            validity = pa.py_buffer(np.packbits(valid, bitorder="little"))
    if values.dtype == np.bool_:
        return pa.Array.from_buffers(pa.bool_(), n, [validity, pa.py_buffer(np.packbits(values, bitorder="little"))],
                                     null_count=nulls)
    values = np.ascontiguousarray(values)
    if not values.dtype.isnative:
        values = values.astype(values.dtype.newbyteorder("="))
    atype = getattr(pa, _ARROW_TYPES[values.dtype.name])()
    return pa.Array.from_buffers(atype, n, [validity, pa.py_buffer(values)], null_count=nulls)


class _ArrowStreamCapsule:
    """Exposes a pyarrow Table through the Arrow PyCapsule stream protocol only (see _ArrowCapsule)."""

    __slots__ = ("_table",)

    def __init__(self, table: Any) -> None:
        self._table = table

    def __arrow_c_stream__(self, requested_schema: Any = None) -> Any:
        return self._table.__arrow_c_stream__(requested_schema)


def polars_from_arrow_table(table: Any) -> Any:
    """A polars DataFrame over a pyarrow Table, zero-copy via the C stream interface (one chunk per column)."""
    import polars as pl

    return pl.DataFrame(_ArrowStreamCapsule(table.combine_chunks() if table.num_rows else table))


def polars_from_numpy(values: Any, name: str = "", valid: Any = None) -> Any:
    """A polars Series over a 1-d numpy array (zero-copy for numbers), null where ~valid (no numpy.ma import)."""
    return polars_from_arrow(arrow_from_numpy(values, valid), name)
