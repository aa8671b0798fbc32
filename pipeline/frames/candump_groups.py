"""The grouped hand-off from the candump log reader to the decoder: a chunk's frames sorted by key.

`GroupedFrames` is what FrameDecoder.decode_grouped takes: the frames of one stretch of a log sorted by
(bus, id, extended) in the parsing threads, so they reach the decoder without a frames table or a string
group-by in between (`CandumpLogChunks(..., grouped=True)` in `candump.py` yields them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from pipeline.core.startup import lazy_import
from pipeline.frames.candump_fast import _U64, _Parsed

pl = lazy_import("polars")  # on first use: decoding a candump log to Parquet needs no polars


@dataclass
class GroupedFrames:
    """The frames of one stretch of a log sorted by key (bus, id, extended): group g is rows
    ``bounds[g]:bounds[g+1]`` of every array, its frames in file order. What FrameDecoder.decode_grouped
    takes: the frames reach the decoder without a frames table or a string group-by in between.

    `first` holds each group's first line number; payloads are either the first 8 bytes as one
    little-endian word (`views`, [n] uint64, when every payload has <= 8 bytes: classic CAN), or inline
    Arrow binary views (`views`, [n, 2] uint64, <= 12 bytes), or a zero-padded byte matrix (`mat`).
    """

    keys: list[tuple[str, int, bool]]
    first: np.ndarray
    bounds: np.ndarray
    line: np.ndarray
    t_ns: np.ndarray
    lens: np.ndarray
    views: np.ndarray | None
    mat: np.ndarray | None

    def shift_lines(self, offset: int) -> None:
        """Make chunk-relative line numbers file-global."""
        self.line = self.line + offset
        self.first = self.first + offset


def _byte_matrix(flat: np.ndarray, starts: np.ndarray, lens: np.ndarray, width: int) -> np.ndarray:
    """[n, width] uint8: the bytes flat[starts[i] : starts[i] + lens[i]] of each row, zero-padded."""
    cols = np.arange(width, dtype=np.int64)
    ok = cols[None, :] < lens[:, None]
    idx = np.where(ok, starts[:, None] + cols, 0)
    return np.where(ok, flat[idx] if flat.size else np.uint8(0), np.uint8(0)).astype(np.uint8)


def _views_payloads(views16: np.ndarray, long_data: np.ndarray, lens: np.ndarray, width: int) -> np.ndarray:
    """[n, width] payload bytes of parser views: inline bytes, or `long_data` at the view's offset."""
    n = views16.shape[0]
    rows16 = np.arange(n, dtype=np.int64) * 16 + 4
    inline = lens <= 12
    starts = np.where(inline, rows16, 0)
    mat = _byte_matrix(views16.reshape(-1), starts, np.where(inline, lens, 0), width)
    lg = np.flatnonzero(~inline)
    if lg.size:
        off = np.ascontiguousarray(views16[lg, 12:16]).view("<i4")[:, 0].astype(np.int64)
        mat[lg] = _byte_matrix(long_data, off, lens[lg], width)
    return mat


def _group_frames(line: np.ndarray, t_ns: np.ndarray, bus_code: np.ndarray, names: list[str],
                  can_id: np.ndarray, extended: np.ndarray, lens: np.ndarray, views: np.ndarray | None,
                  mat: np.ndarray | None) -> GroupedFrames:
    """Sort frames by (bus, extended, id) key, stably, so each key's frames are contiguous in file order.

    Standard ids get dense codes by table lookup over bus x 2048 and the sort is numpy's radix sort
    (counting, O(n)); extended ids (29 bits) fall back to np.unique.
    """
    nb = max(1, len(names))
    code64 = bus_code.astype(np.int64) * 2048 + can_id.astype(np.int64)
    if extended.any():
        ext_key = nb * 2048 + bus_code.astype(np.int64) * (1 << 29) + can_id.astype(np.int64)
        code64 = np.where(extended, ext_key, code64)
        uniq, code = np.unique(code64, return_inverse=True)
        code = code.ravel()
    else:
        present = np.zeros(nb * 2048, bool)
        present[code64] = True
        uniq = np.flatnonzero(present)
        lut = np.cumsum(present) - 1
        code = lut[code64]
    ngroups = uniq.shape[0]
    order = np.argsort(code.astype(np.uint16) if ngroups <= 65535 else code, kind="stable")
    counts = np.bincount(code, minlength=ngroups)
    bounds = np.zeros(ngroups + 1, np.int64)
    np.cumsum(counts, out=bounds[1:])
    keys: list[tuple[str, int, bool]] = []
    for k in uniq.tolist():
        if k < nb * 2048:
            keys.append((names[k // 2048], k % 2048, False))
        else:
            k -= nb * 2048
            keys.append((names[k >> 29], k & ((1 << 29) - 1), True))
    line_o = line[order]
    return GroupedFrames(
        keys=keys,
        first=line_o[bounds[:-1]] if ngroups else np.zeros(0, np.int64),
        bounds=bounds,
        line=line_o,
        t_ns=t_ns[order],
        lens=lens[order],
        views=None if views is None else np.take(views, order, axis=0),
        mat=None if mat is None else np.take(mat, order, axis=0),
    )


def _group_parsed(p: _Parsed) -> GroupedFrames:
    """Group the frames of one parsed chunk (worker side; line numbers relative to the chunk)."""
    lens = p.dlc  # uint8
    longest = int(lens.max()) if lens.size else 0
    if longest <= 8:  # classic CAN: the payload bytes as one word (half the memory of a view)
        v = p.views.view(np.uint64).reshape(-1, 2)
        word = v[:, 0] >> _U64(32)
        word |= v[:, 1] << _U64(32)
        views, mat = word, None
    elif longest <= 12:
        views, mat = p.views.view(np.uint64).reshape(-1, 2), None
    else:
        views, mat = None, _views_payloads(p.views, p.long_data, lens, int(lens.max()))
    return _group_frames(p.line, p.t_ns, p.bus_code, p.bus_names, p.can_id, p.extended, lens, views, mat)


def _group_with_slow(p: _Parsed, slow: pl.DataFrame) -> tuple[GroupedFrames, np.ndarray]:
    """Group a chunk's fast-path frames together with its tolerant-path frames (`slow`, with `line`).

    Returns the groups and the chunk's timestamps in file order (for the back-in-time counts)."""
    names = list(p.bus_names)
    index = {nm: i for i, nm in enumerate(names)}
    slow_names = slow["bus"].to_list()
    for nm in dict.fromkeys(slow_names):
        index.setdefault(nm, len(index))
    names = list(index)
    slow_code = np.array([index[nm] for nm in slow_names], np.int32)
    data = slow["data"].to_arrow()
    if isinstance(data, pa.ChunkedArray):
        data = pa.concat_arrays(data.chunks) if data.num_chunks != 1 else data.chunk(0)
    bufs = data.buffers()
    offs = np.frombuffer(bufs[1], np.int64, count=len(data) + 1, offset=8 * data.offset)
    flat = np.frombuffer(bufs[2], np.uint8) if bufs[2] is not None else np.zeros(0, np.uint8)
    slow_lens = np.diff(offs).astype(np.int64)
    fast_lens = p.dlc.astype(np.int64)
    lens = np.concatenate([fast_lens, slow_lens])
    width = max(1, int(lens.max(initial=0)))
    mat = np.zeros((lens.shape[0], width), np.uint8)
    mat[: fast_lens.shape[0]] = _views_payloads(p.views, p.long_data, fast_lens, width)
    mat[fast_lens.shape[0] :] = _byte_matrix(flat, offs[:-1], slow_lens, width)
    line = np.concatenate([p.line, slow["line"].to_numpy().astype(np.int64)])
    order = np.argsort(line, kind="stable")
    t = np.concatenate([p.t_ns, slow["t_ns"].to_numpy().astype(np.int64)])[order]
    g = _group_frames(
        line[order], t, np.concatenate([p.bus_code, slow_code])[order], names,
        np.concatenate([p.can_id, slow["id"].to_numpy().astype(np.uint32)])[order],
        np.concatenate([p.extended, slow["extended"].to_numpy().astype(bool)])[order],
        lens[order], None, mat[order],
    )
    return g, t
