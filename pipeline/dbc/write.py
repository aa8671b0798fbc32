"""Write decoded message tables as one zstd Parquet file per message, with units and provenance in metadata.

Column metadata (Arrow field metadata, read back by pyarrow): ``unit`` and, where the DBC has them,
``choices`` (JSON {raw value: label}), ``comment``, ``scale``, ``offset``. File metadata: ``n2c.message``,
``n2c.frame_id``, ``n2c.extended``, ``n2c.length``, ``n2c.dbc_path``, ``n2c.dbc_sha256``, ``n2c.dbcs`` (all
DBCs of the decode), ``n2c.choices`` (JSON column -> {value: label}), ``n2c.counts``, ``n2c.source``.

Encodings (all zstd): `t_ns` delta-encoded (timestamps rise steadily), `bus`, `j1939_sa` and signals of
at most 12 raw bits dictionary-encoded (few distinct values), wider float signals BYTE_STREAM_SPLIT
(byte planes compress well and encode fast), wider integer signals plain; min/max statistics on every
column but `bus`. Every file is written to a
temporary file in the output directory and renamed into place, so no partial file survives a crash.

`write_messages` writes a whole DecodeResult at once; `MessageFiles` appends the tables of a decode in
chunks and finishes the files when the totals are known. Its row groups hold ROW_GROUP_ROWS rows each
(the last one the rest), whatever the chunks were, so a file's bytes do not depend on the chunk size.
"""

from __future__ import annotations

import io
import json
import os
import re
import struct
import threading
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from pipeline.core.atomic import move_into_place, temp_path, write_atomic
from pipeline.core.startup import lazy_import
from pipeline.dbc.decode import DecodeResult, DecodeTotals, MessageCounts, MessageTable, MessageTotal
from pipeline.dbc.plan import MessagePlan

pa = lazy_import("pyarrow")  # on first use: a stage process imports this module before its work
pq = lazy_import("pyarrow.parquet")

_SAFE_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")
_DICTIONARY_MAX_BITS = 12
_HEAD_COLUMNS = ("t_ns", "bus", "j1939_sa")
# Rows per Parquet row group of MessageFiles: fixed, so the files' bytes do not depend on how the decode was
# chunked; each message holds at most this many rows (copied out of its chunk) until they are written.
ROW_GROUP_ROWS = 65_536


def _column_meta(plan: MessagePlan) -> dict[str, dict[bytes, bytes]]:
    meta: dict[str, dict[bytes, bytes]] = {
        "t_ns": {b"unit": b"ns", b"description": b"UTC epoch nanoseconds of the frame"},
        "bus": {b"unit": b"", b"description": b"CAN interface or channel"},
        "j1939_sa": {b"unit": b"", b"description": b"J1939 source address (low byte of the frame id)"},
    }
    for s in plan.signals:
        m = {b"unit": s.unit.encode(), b"dbc_signal": s.name.encode(),
             b"scale": repr(s.scale).encode(), b"offset": repr(s.offset).encode()}
        if s.choices:
            m[b"choices"] = json.dumps({str(k): v for k, v in s.choices.items()}, sort_keys=True).encode()
        if s.comment:
            m[b"comment"] = s.comment.encode()
        meta[s.column] = m
    return meta


def _file_meta(name: str, table: MessageTable | MessageTotal, counts: MessageCounts,
               dbc_sha256: Mapping[str, str] | None, source: str) -> dict[bytes, bytes]:
    plan = table.plan
    meta = {
        "n2c.message": plan.name,
        "n2c.table": name,
        "n2c.frame_id": str(plan.frame_id),
        "n2c.extended": json.dumps(plan.extended),
        "n2c.length": str(plan.length),
        "n2c.dbc_path": table.dbc.path,
        "n2c.dbc_sha256": table.dbc.sha256,
        "n2c.dbcs": json.dumps(dict(dbc_sha256 or {}), sort_keys=True),
        "n2c.choices": json.dumps({c: {str(k): v for k, v in ch.items()} for c, ch in plan.choices().items()},
                                  sort_keys=True),
        "n2c.units": json.dumps({s.column: s.unit for s in plan.signals}, sort_keys=True),
        "n2c.counts": json.dumps(counts.to_dict(), sort_keys=True),
        "n2c.source": source,
    }
    return {k.encode(): v.encode() for k, v in meta.items()}


def _schema(columns: pa.Schema, plan: MessagePlan, file_meta: dict[bytes, bytes]) -> pa.Schema:
    cmeta = _column_meta(plan)
    return pa.schema([f.with_metadata(cmeta.get(f.name, {})) for f in columns], metadata=file_meta)


def message_arrow_table(table: MessageTable, *, dbc_sha256: Mapping[str, str] | None = None,
                        source: str = "", counts: MessageCounts | None = None) -> pa.Table:
    """The Arrow table of one decoded message with its column and file metadata attached.

    `counts` (default: the table's own) goes into ``n2c.counts``: a chunked decode passes the totals.
    """
    at = table.arrow
    meta = _file_meta(table.name, table, counts or table.counts, dbc_sha256, source)
    return pa.Table.from_arrays(at.columns, schema=_schema(at.schema, table.plan, meta))


def parquet_options(schema: pa.Schema, plan: MessagePlan) -> dict[str, Any]:
    """pyarrow.parquet writer options for a message table (see the module docstring for the encodings)."""
    bits = {s.column: s.length for s in plan.signals}
    dictionary: list[str] = []
    encoding: dict[str, str] = {}
    for f in schema:
        if f.name == "t_ns":
            encoding[f.name] = "DELTA_BINARY_PACKED"
        elif f.name in _HEAD_COLUMNS or bits.get(f.name, 64) <= _DICTIONARY_MAX_BITS:
            dictionary.append(f.name)
        elif pa.types.is_floating(f.type):
            encoding[f.name] = "BYTE_STREAM_SPLIT"
        else:
            encoding[f.name] = "PLAIN"
    # min/max statistics for every column but `bus`: string statistics cost a comparison per row (a
    # tenth of the write) and say little about a column of a few interface names
    statistics = [f.name for f in schema if f.name != "bus"]
    return {"compression": "zstd", "use_dictionary": dictionary, "column_encoding": encoding,
            "write_statistics": statistics}


def _check_names(names) -> None:  # noqa: ANN001
    for name in names:
        if not _SAFE_NAME.match(name):
            raise ValueError(f"message name {name!r} is not usable as a file name")


def write_message_file(table: MessageTable, out_dir: str | os.PathLike[str], *,
                       dbc_sha256: Mapping[str, str] | None = None, source: str = "") -> Path:
    """Write one decoded message to `<out_dir>/<name>.parquet` atomically (temp file, then rename)."""
    _check_names([table.name])
    at = message_arrow_table(table, dbc_sha256=dbc_sha256, source=source)
    options = parquet_options(at.schema, table.plan)
    return write_atomic(Path(out_dir) / f"{table.name}.parquet",
                        lambda tmp: pq.write_table(at, tmp, **options))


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
    _check_names(result.messages)
    names = sorted(result.messages)

    def write_one(name: str) -> Path:
        return write_message_file(result.messages[name], out, dbc_sha256=dbc_sha256, source=source)

    # pyarrow releases the GIL while encoding and compressing: one thread per core
    with ThreadPoolExecutor(max_workers=max(1, min(len(names), os.cpu_count() or 1))) as pool:
        written = dict(zip(names, pool.map(write_one, names), strict=True))
    return written


# ----------------------------------------------------------------------------------- chunked writing


def _replace_footer(path: Path, schema: pa.Schema, options: dict[str, Any]) -> None:
    """Give a closed Parquet file the schema (and so the file metadata) `schema`, keeping its row groups.

    Parquet keeps all metadata in the footer at the end of the file, and pyarrow serialises the Arrow
    schema into it when the writer opens, before the totals are known. The footer is rebuilt from an
    empty file written with the final schema plus the file's own row-group metadata (offsets unchanged,
    as the data pages stay where they are) and written over the old one.
    """
    old = pq.read_metadata(path)
    empty = io.BytesIO()
    pq.ParquetWriter(empty, schema, **options).close()
    meta = pq.read_metadata(pa.BufferReader(empty.getvalue()))
    meta.append_row_groups(old)
    footer = io.BytesIO()
    meta.write_metadata_file(footer)
    tail = footer.getvalue()  # b"PAR1" + metadata + length + b"PAR1"
    if tail[:4] != b"PAR1" or tail[-4:] != b"PAR1":
        raise RuntimeError(f"{path}: unexpected Parquet footer layout from pyarrow")
    with open(path, "r+b") as fh:
        size = fh.seek(0, os.SEEK_END)
        fh.seek(size - 8)
        (length,) = struct.unpack("<i", fh.read(4))
        data_end = size - 8 - length
        fh.truncate(data_end)
        fh.seek(data_end)
        fh.write(tail[4:])


class MessageFiles:
    """Per-message Parquet files that grow one row group per decoded chunk; `commit` makes them final.

    `add(table)` may be called from several threads (one message at a time per thread). Until `commit`,
    rows go to temporary files in `out_dir`; `commit(totals)` writes the totals into each file's metadata,
    restores time order where a later chunk started before an earlier one ended (MessageTotal.resort;
    that message is then re-read and rewritten), and renames every file into place. `abort()` (or an
    exception inside a `with` block) removes the temporary files: nothing partial is left behind.
    """

    def __init__(self, out_dir: str | os.PathLike[str], *, dbc_sha256: Mapping[str, str] | None = None,
                 source: str = "") -> None:
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.dbc_sha256 = dict(dbc_sha256 or {})
        self.source = source
        self._lock = threading.Lock()
        self._open: dict[str, tuple[pq.ParquetWriter, Path, pa.Schema, dict[str, Any]]] = {}
        self._chunks: dict[str, int] = {}
        self._pending: dict[str, list[pa.Table]] = {}  # rows not yet written, fewer than ROW_GROUP_ROWS

    def __enter__(self) -> MessageFiles:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:  # noqa: ANN001
        if exc_type is not None:
            self.abort()

    def add(self, table: MessageTable) -> None:
        """Append one chunk's table of a message (opening its temporary file on first use); full row
        groups of ROW_GROUP_ROWS rows are written, the rest waits for the next chunk or `commit`."""
        _check_names([table.name])
        at = message_arrow_table(table, dbc_sha256=self.dbc_sha256, source=self.source)
        with self._lock:
            entry = self._open.get(table.name)
            if entry is None:
                tmp = temp_path(self.out / f"{table.name}.parquet")
                options = parquet_options(at.schema, table.plan)
                entry = (pq.ParquetWriter(tmp, at.schema, **options), tmp, at.schema, options)
                self._open[table.name] = entry
                self._pending[table.name] = []
            self._chunks[table.name] = self._chunks.get(table.name, 0) + 1
        _, _, schema, _ = entry
        if not at.schema.equals(schema, check_metadata=False):
            raise ValueError(f"{table.name}: chunk schema {at.schema} differs from the first chunk's "
                             f"{schema}")
        if at.num_rows:
            self._pending[table.name].append(pa.Table.from_arrays(at.columns, schema=schema))
        self._write_rows(table.name, final=False)

    def _write_rows(self, name: str, *, final: bool) -> None:
        """Write the message's waiting rows as whole row groups (`final`: the rest too); keep a copy of the
        rest, so that the chunk's own buffers can go."""
        writer, _, _, _ = self._open[name]
        parts = self._pending[name]
        rows = sum(p.num_rows for p in parts)
        full = rows if final else rows - rows % ROW_GROUP_ROWS
        if full == 0:
            return
        table = pa.concat_tables(parts) if len(parts) > 1 else parts[0]
        _write_row_groups(writer, table.slice(0, full))
        rest = table.slice(full)
        self._pending[name] = [_copy(rest)] if rest.num_rows else []

    def commit(self, totals: DecodeTotals,
               resort: Callable[[Path, Path, dict[str, Any]], None] | None = None) -> dict[str, Path]:
        """Finish every file with the totals' counts and rename it into place; returns name -> path."""
        written: dict[str, Path] = {}
        try:
            for name in sorted(self._open):
                writer, tmp, schema, options = self._open[name]
                self._write_rows(name, final=True)
                writer.close()
                total = totals.messages[name]
                final = schema.with_metadata(_file_meta(name, total, total.counts, self.dbc_sha256,
                                                        self.source))
                if total.resort:
                    (resort or _resort_by_time)(tmp, tmp, options)
                _replace_footer(tmp, final, options)  # always, so that the bytes do not depend on the chunks
                written[name] = self.out / f"{name}.parquet"
            for name in sorted(self._open):
                move_into_place(self._open[name][1], written[name])
        except BaseException:
            self.abort()
            raise
        self._open.clear()
        self._pending.clear()
        return written

    def abort(self) -> None:
        """Close and delete every temporary file (idempotent)."""
        for writer, tmp, _, _ in self._open.values():
            try:
                writer.close()
            except Exception:  # noqa: BLE001 - cleaning up after another error
                pass
            tmp.unlink(missing_ok=True)
        self._open.clear()
        self._pending.clear()


def _copy(table: pa.Table) -> pa.Table:
    """The rows of `table` in buffers of their own (a slice would keep its parent's buffers alive)."""
    import numpy as np

    from pipeline.core.startup import arrow_from_numpy

    return table.take(arrow_from_numpy(np.arange(table.num_rows, dtype=np.int64)))


def _write_row_groups(writer: pq.ParquetWriter, table: pa.Table) -> None:
    """Write `table` as row groups of ROW_GROUP_ROWS rows (the last one the rest), each from contiguous
    arrays, so that the pages, and so the bytes, do not depend on how the table was chunked in memory."""
    for start in range(0, table.num_rows, ROW_GROUP_ROWS):
        writer.write_table(table.slice(start, ROW_GROUP_ROWS).combine_chunks(), row_group_size=ROW_GROUP_ROWS)


def _resort_by_time(src: Path, dst: Path, options: dict[str, Any]) -> None:
    """Rewrite a message file stable-sorted by t_ns (needs that one message's table in memory)."""
    import numpy as np

    from pipeline.core.startup import arrow_from_numpy

    table = pq.read_table(src)
    order = np.argsort(table.column("t_ns").to_numpy(), kind="stable")
    table = table.take(arrow_from_numpy(order))
    with pq.ParquetWriter(dst, table.schema, **options) as writer:
        _write_row_groups(writer, table)
