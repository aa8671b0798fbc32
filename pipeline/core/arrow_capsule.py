"""Arrow buffers -> polars, zero-copy and import-light, through the Arrow C data interface.

`polars_from_arrow` / `polars_from_numpy` / `polars_from_arrow_table` hand Arrow buffers to polars as
PyCapsules: `pl.from_arrow` would import pyarrow.compute, `pl.Series(ndarray)` numpy.ma, and
`pa.array(ndarray)` pandas (~0.25 s together), none of which a decode needs. `arrow_from_numpy` wraps a
numpy array's buffer as a pyarrow Array (zero-copy except bools). numpy, pyarrow and polars are imported
by the functions, so importing this module costs nothing.
"""

from __future__ import annotations

from typing import Any


class _ArrowCapsule:
    """Exposes a pyarrow array via the Arrow PyCapsule protocol only (so polars skips its pyarrow path)."""

    __slots__ = ("_array",)

    def __init__(self, array: Any) -> None:
        self._array = array

    def __arrow_c_array__(self, requested_schema: Any = None) -> Any:
        return self._array.__arrow_c_array__(requested_schema)


def polars_from_arrow(array: Any, name: str = "") -> Any:
    """A polars Series over a pyarrow Array, zero-copy via the C data interface (without pyarrow.compute)."""
    import polars as pl

    return pl.Series(name, _ArrowCapsule(array)).alias(name)


_ARROW_TYPES = {"int64": "int64", "uint64": "uint64", "float64": "float64", "int32": "int32",
                "uint32": "uint32", "uint8": "uint8", "int8": "int8", "uint16": "uint16", "int16": "int16",
                "float32": "float32"}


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
        return pa.Array.from_buffers(pa.bool_(), n,
                                     [validity, pa.py_buffer(np.packbits(values, bitorder="little"))],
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
    """A polars DataFrame over a pyarrow Table, zero-copy via the C stream interface (a chunk per column)."""
    import polars as pl

    return pl.DataFrame(_ArrowStreamCapsule(table.combine_chunks() if table.num_rows else table))


def polars_from_numpy(values: Any, name: str = "", valid: Any = None) -> Any:
    """A polars Series of a 1-d numpy array (zero-copy for numbers), null where ~valid (without numpy.ma)."""
    return polars_from_arrow(arrow_from_numpy(values, valid), name)
