"""The peer pipeline for the decode benchmark: python-can LogReader -> cantools decode_message -> Parquet.

This is how one would do it without n2c: one Python call per frame. Usage:
    python -m bench.peer_decode LOG DBC OUTDIR
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import can
import cantools
import polars as pl


def main(log: str, dbc: str, out: str) -> int:
    db = cantools.database.load_file(dbc)
    by_id = {m.frame_id: m for m in db.messages}
    rows: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for msg in can.LogReader(log):
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        m = by_id.get(msg.arbitration_id)
        if m is None or len(msg.data) != m.length:
            continue
        values = m.decode(bytes(msg.data), decode_choices=False, scaling=True)
        cols = rows[m.name]
        cols["t_ns"].append(round(msg.timestamp * 1e9))
        cols["bus"].append(msg.channel)
        for name in (s.name for s in m.signals):
            cols[name].append(values.get(name))
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    for name, cols in rows.items():
        pl.DataFrame(dict(cols), strict=False).write_parquet(outdir / f"{name}.parquet", compression="zstd")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:4]))
