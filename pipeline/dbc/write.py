"""Write decoded message tables as one zstd Parquet file per message, with units and provenance in metadata.

Column metadata (Arrow field metadata, read back by pyarrow): ``unit`` and, where the DBC has them,
``choices`` (JSON {raw value: label}), ``comment``, ``scale``, ``offset``. File metadata: ``n2c.message``,
``n2c.frame_id``, ``n2c.extended``, ``n2c.length``, ``n2c.dbc_path``, ``n2c.dbc_sha256``, ``n2c.dbcs`` (all
DBCs of the decode), ``n2c.choices`` (JSON column -> {value: label}), ``n2c.counts``, ``n2c.source``.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.dbc.decode import DecodeResult, MessageTable

_SAFE_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")


def _column_meta(table: MessageTable) -> dict[str, dict[bytes, bytes]]:
    meta: dict[str, dict[bytes, bytes]] = {
        "t_ns": {b"unit": b"ns", b"description": b"UTC epoch nanoseconds of the frame"},
        "bus": {b"unit": b"", b"description": b"CAN interface or channel"},
        "j1939_sa": {b"unit": b"", b"description": b"J1939 source address (low byte of the frame id)"},
    }
    for s in table.plan.signals:
        m = {b"unit": s.unit.encode(), b"dbc_signal": s.name.encode(),
             b"scale": repr(s.scale).encode(), b"offset": repr(s.offset).encode()}
        if s.choices:
            m[b"choices"] = json.dumps({str(k): v for k, v in s.choices.items()}, sort_keys=True).encode()
        if s.comment:
            m[b"comment"] = s.comment.encode()
        meta[s.column] = m
    return meta


def message_arrow_table(table: MessageTable, *, dbc_sha256: Mapping[str, str] | None = None,
                        source: str = "") -> pa.Table:
    """The Arrow table of one decoded message with its column and file metadata attached."""
    at = table.df.to_arrow()
    cmeta = _column_meta(table)
    fields = [f.with_metadata(cmeta.get(f.name, {})) for f in at.schema]
    plan = table.plan
    file_meta = {
        "n2c.message": plan.name,
        "n2c.table": table.name,
        "n2c.frame_id": str(plan.frame_id),
        "n2c.extended": json.dumps(plan.extended),
        "n2c.length": str(plan.length),
        "n2c.dbc_path": table.dbc.path,
        "n2c.dbc_sha256": table.dbc.sha256,
        "n2c.dbcs": json.dumps(dict(dbc_sha256 or {}), sort_keys=True),
        "n2c.choices": json.dumps({c: {str(k): v for k, v in ch.items()} for c, ch in plan.choices().items()},
                                  sort_keys=True),
        "n2c.units": json.dumps({s.column: s.unit for s in plan.signals}, sort_keys=True),
        "n2c.counts": json.dumps(table.counts.to_dict(), sort_keys=True),
        "n2c.source": source,
    }
    schema = pa.schema(fields, metadata={k.encode(): v.encode() for k, v in file_meta.items()})
    return pa.Table.from_arrays(at.columns, schema=schema)


def write_messages(
    result: DecodeResult,
    out_dir: str | os.PathLike[str],
    *,
    dbc_sha256: Mapping[str, str] | None = None,
    source: str = "",
) -> dict[str, Path]:
    """Write `<out_dir>/<MESSAGE>.parquet` (zstd) for every decoded message, atomically; returns name -> path.

    `dbc_sha256` records every DBC of the decode (e.g. BusDbcs.sha256()); each file also carries the sha256
    of the DBC that defined its message. `source` names the input recording.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name in result.messages:
        if not _SAFE_NAME.match(name):
            raise ValueError(f"message name {name!r} is not usable as a file name")

    def write_one(name: str) -> Path:
        table = message_arrow_table(result.messages[name], dbc_sha256=dbc_sha256, source=source)
        path = out / f"{name}.parquet"
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".parquet.tmp", dir=out)
        os.close(fd)
        try:
            pq.write_table(table, tmp, compression="zstd")
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    # pyarrow releases the GIL while encoding and compressing: one thread per core
    names = sorted(result.messages)
    with ThreadPoolExecutor(max_workers=max(1, min(len(names), os.cpu_count() or 1))) as pool:
        written = dict(zip(names, pool.map(write_one, names), strict=True))
    return written
