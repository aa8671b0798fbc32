"""The candump log reader's fast path: one 2 MiB chunk of ``-l``/``-L`` log lines parsed with numpy,
never looping over lines in Python (numpy releases the GIL in its array operations, so `candump.py` runs
this in a pool of threads, one chunk each).

In each chunk the lines that share a header layout (timestamp widths and interface name, usually all of
them) are parsed together: one fixed-width gather per line fetches the header, timestamps are converted
eight digits at a time in uint64 lanes, and payloads are decoded two hex digits per table lookup straight
into Arrow binary views. Lines in any other layout (padded interface names, tabs, dotted data, ...) are
left as `_Parsed.residual` for the tolerant regex pass in `candump.py`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import as_strided

from pipeline.frames.candump_common import (
    _MAX_SEC,
    _NS,
    CAN_EFF_MASK,
    CAN_ERR_FLAG,
    CAN_RTR_FLAG,
)
from pipeline.frames.candump_input import _Chunk

_HEXVAL = np.full(256, 255, np.uint8)
for _i, _c in enumerate(b"0123456789"):
    _HEXVAL[_c] = _i
for _i, _c in enumerate(b"abcdef"):
    _HEXVAL[_c] = 10 + _i
    _HEXVAL[_c - 32] = 10 + _i


def _rows(buf: np.ndarray, pos: np.ndarray, width: int) -> np.ndarray:
    """`width` bytes starting at each position, as an (n, width) uint8 array (one gather).

    The buffer is seen as overlapping `width`-byte records (a void dtype, stride 1) and the records are
    gathered: a one-dimensional gather of fixed-size items, which numpy runs without the GIL. The same
    gather over an (n, width) strided uint8 view holds the GIL, so the parsing threads would queue on it
    (measured: 2.6x slower on one thread, no gain at all from a second).
    """
    if buf.ndim != 1 or not buf.flags.c_contiguous:
        view = as_strided(buf, shape=(buf.shape[0] - width + 1, width), strides=(1, 1), writeable=False)
        return view[pos]
    records = np.ndarray((buf.shape[0] - width + 1,), dtype=np.dtype((np.void, width)), buffer=buf,
                         strides=(1,))
    return records[pos].view(np.uint8).reshape(-1, width)


# ------------------------------------------------------------------------------- log: numpy fast path
#
# A "template" is the header layout of one line: the widths of the seconds and fraction digits,
# the spaces before the interface name (candump pads names with "%*s") and the name itself, e.g.
# ``(1600000000.123456) can0 `` -> (10, 6, 1, b"can0"). Within a template every field sits at a
# fixed offset from the line start, so one fixed-width gather per line fetches the whole header and
# each check or conversion is one vector operation over a column. A chunk is parsed in a few
# template passes (real logs have one or two layouts); what no template matches goes to the
# tolerant regex path.

_MAX_TEMPLATES = 8
# interface names: printable ASCII without space, '#', '(' and ')'
_TEMPLATE_RE = re.compile(rb"\((\d{1,10})\.(\d{1,9})\)( {1,16})([\x21\x22\x24-\x27\x2a-\x7e]{1,16}) ")
_U64 = np.uint64
_ASCII0 = _U64(0x3030303030303030)
_DIGIT_TEST = _U64(0x7676767676767676)
_HIGH_BITS = _U64(0x8080808080808080)


def _pair_table() -> np.ndarray:
    """65536-entry table: two ASCII hex digits (a little-endian uint16) -> byte value, 0xFFFF if not hex."""
    val = np.full(256, 0xFFFF, np.uint32)
    for i, c in enumerate(b"0123456789abcdef"):
        val[c] = i
        val[ord(chr(c).upper())] = i
    hi = val[np.arange(65536) & 0xFF]
    lo = val[np.arange(65536) >> 8]
    table = (hi << 4) | lo
    table[(hi > 15) | (lo > 15)] = 0xFFFF
    return table.astype(np.uint16)


_HEXPAIR = _pair_table()
# per count 0..8 of hex pairs to keep: the two uint64 masks over 8 uint16 pair values
_PAIR_KEEP = np.array([[(1 << (16 * min(k, 4))) - 1, (1 << (16 * max(k - 4, 0))) - 1] for k in range(9)],
                      np.uint64)


def _hex_pairs(chars: np.ndarray) -> np.ndarray:
    """(n, 2k) ASCII hex chars -> (n, k) uint16 byte values (0xFFFF where a pair is not hex)."""
    return np.take(_HEXPAIR, np.ascontiguousarray(chars).view(np.uint16))


def _swar_digits(lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each uint64 lane holds 8 ASCII digits (first = most significant): (values, lane has a non-digit).

    Byte-parallel ("SWAR") conversion: three multiply-shift-mask steps turn 8 digits into a number.
    """
    t = lanes ^ _ASCII0
    bad = t + _DIGIT_TEST
    bad |= t
    bad &= _HIGH_BITS
    v = t * _U64(10)
    t >>= _U64(8)
    v += t
    v &= _U64(0x00FF00FF00FF00FF)
    t = v >> _U64(16)
    v *= _U64(100)
    v += t
    v &= _U64(0x0000FFFF0000FFFF)
    t = v >> _U64(32)
    v *= _U64(10000)
    v += t
    v &= _U64(0xFFFFFFFF)
    return v, bad


def _template_time(rows: np.ndarray, ws: int, wf: int) -> tuple[np.ndarray, np.ndarray]:
    """t_ns and validity from the digit columns of a header gather (integer arithmetic, exact)."""
    m = rows.shape[0]
    width = 16 if wf <= 6 else 24  # 10 second digits + 6 (or 9) fraction digits, zero-padded
    digits = np.full((m, width), 48, np.uint8)
    digits[:, 10 - ws : 10] = rows[:, 1 : 1 + ws]
    digits[:, 10 : 10 + wf] = rows[:, 2 + ws : 2 + ws + wf]
    v, bad = _swar_digits(digits.view(np.uint64))
    anybad = bad[:, 0] | bad[:, 1]
    if width == 24:
        anybad |= bad[:, 2]
    hi, mid = v[:, 0], v[:, 1]
    sec = hi * _U64(100)
    sec += mid // _U64(1_000_000)
    ok = (anybad == 0) & (sec <= _U64(_MAX_SEC))
    if width == 16:  # the 16 digits are sec * 1e6 + microseconds
        t = hi * _U64(100_000_000)
        t += mid
        t *= _U64(1000)
    else:  # 19 significant digits: sec * 1e9 + ns, then 5 padding zeros
        t = hi * _U64(100_000_000_000)
        t += mid * _U64(1000)
        t += v[:, 2] // _U64(100_000)
    t[~ok] = 0
    return t.view(np.int64), ok


def _as_u64_keys(chars: np.ndarray) -> np.ndarray:
    """(n, L<=16) bytes -> (n, 2) uint64 keys, zero-padded (names hold no zero bytes, so keys are unique)."""
    keys = np.zeros((chars.shape[0], 16), np.uint8)
    keys[:, : chars.shape[1]] = chars
    return keys.view(np.uint64)


@dataclass
class _PassResult:
    """Lines of one template pass that parsed (indices into the chunk) and their fields."""

    idx: np.ndarray
    kind: np.ndarray  # 0 frame, 1 remote, 2 error
    t_ns: np.ndarray
    can_id: np.ndarray
    extended: np.ndarray
    fd: np.ndarray
    nbytes: np.ndarray
    data_start: np.ndarray
    tx: np.ndarray
    bus_code: np.ndarray
    bus_names: list[str]


def _group_keys(keys: np.ndarray, few: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Codes 0..k-1 and the k distinct rows of a [n, 2] uint64 key array (interface names).

    A log has a handful of interfaces: one vectorised equality pass per distinct name is several times
    faster than np.unique(axis=0)'s sort; past `few` names it falls back to np.unique for the rest.
    """
    codes = np.empty(len(keys), np.int32)
    left = np.arange(len(keys))
    uniq: list[np.ndarray] = []
    while left.size and len(uniq) < few:
        k = keys[left[0]]
        eq = (keys[left, 0] == k[0]) & (keys[left, 1] == k[1])
        codes[left[eq]] = len(uniq)
        uniq.append(k)
        left = left[~eq]
    if left.size:
        rest, inv = np.unique(keys[left], axis=0, return_inverse=True)
        codes[left] = inv.ravel().astype(np.int32) + len(uniq)
        uniq.extend(rest)
    return codes, np.array(uniq, dtype=keys.dtype).reshape(-1, 2)


def _decimal_pair_table() -> np.ndarray:
    """65536-entry table: two ASCII decimal digits (a little-endian uint16) -> 0..99, 0xFFFF if not digits."""
    idx = np.arange(65536)
    d0, d1 = (idx & 0xFF) - 48, (idx >> 8) - 48
    ok = (d0 >= 0) & (d0 <= 9) & (d1 >= 0) & (d1 <= 9)
    return np.where(ok, d0 * 10 + d1, 0xFFFF).astype(np.uint16)


_DECPAIR = _decimal_pair_table()


def _time_10_6(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """t_ns and validity for candump's own ``(%010lu.%06lu)`` layout, read as 64-bit lanes in place.

    Seconds: digits 1..8 as one SWAR lane, then digits 9..10 by table; microseconds: bytes 11..18
    (``.dddddd)``) as one lane with the '.' and ')' (checked by the header test) counted as '0'.
    """
    lane_a = rows[:, 1:9].view("<u8")[:, 0]
    if lane_a.shape[0] and bool((lane_a == lane_a[0]).all()):  # the top 8 digits change every 100 s
        v, b = _swar_digits(lane_a[:1].copy())
        sec8, bad_a = v[0], b[0]
    else:
        sec8, bad_a = _swar_digits(lane_a)
    lane = rows[:, 11:19].view("<u8")[:, 0] & _U64(0x00FFFFFFFFFFFF00)
    lane |= _U64(0x3000000000000030)
    us10, bad_b = _swar_digits(lane)  # microseconds x 10
    d2 = np.take(_DECPAIR, rows[:, 9:11].view("<u2")[:, 0])
    sec = d2.astype(_U64)
    sec += sec8 * _U64(100)
    ok = ((bad_b | bad_a) == 0) & (d2 != 0xFFFF) & (sec <= _U64(_MAX_SEC))
    t = sec * _U64(_NS)
    t += us10 * _U64(100)
    t[~ok] = 0
    return t.view(np.int64), ok


def _name_groups(keys: np.ndarray, length: int) -> tuple[np.ndarray, list[bytes]]:
    """Codes and distinct names of interface-name keys ([n, 2] uint64, zero-padded `length` bytes)."""
    codes, uniq = _group_keys(keys)
    return codes, [k.view(np.uint8).tobytes()[:length] for k in uniq]


def _valid_name(name: bytes) -> bool:
    """An interface name candump can print: printable ASCII without space, '#', '(' and ')'."""
    return all(32 < b < 127 and b not in (35, 40, 41) for b in name)


def _template_pass(
    buf: np.ndarray, idx: np.ndarray, s: np.ndarray, e: np.ndarray, ws: int, wf: int, pad: int, iface: bytes
):
    """Parse the lines [s, e) (e = their '\\n') that follow the template; return (result, matched mask).

    `pad` is the number of spaces before the interface name (candump right-aligns names with "%*s").
    Most lines are plain classic frames (hex payload, no CR, direction or len8 suffix): those take a
    short path; the others (CAN FD, remote ``R``, `` T``/`` R``, ``\\r``, ``_<dlc>``) the full checks.
    """
    L = len(iface)
    name_at = 3 + ws + wf + pad
    c = name_at + L + 1  # offset of the CAN id
    length = e - s
    rows = _rows(buf, s, c + 10)
    ok = length >= c + 4
    checks = [(0, 40), (1 + ws, 46), (2 + ws + wf, 41), (c - 1, 32)]
    checks += [(3 + ws + wf + k, 32) for k in range(pad)]
    for off, ch in checks:
        ok &= rows[:, off] == ch
    std = rows[:, c + 3] == 35
    ext = ~std & (rows[:, c + 8] == 35) & (length >= c + 9)
    ok &= std | ext
    t_ns, t_ok = _time_10_6(rows) if (ws, wf) == (10, 6) else _template_time(rows, ws, wf)
    ok &= t_ok

    # interface: compare with the template's name; lines with another name of the same length get codes
    if L <= 8:
        key = rows[:, name_at : name_at + 8].view("<u8")[:, 0]
        if L < 8:
            key = key & _U64((1 << (8 * L)) - 1)
        tkey = int.from_bytes(iface, "little")
        other = key != _U64(tkey)
    else:
        keys2 = _as_u64_keys(rows[:, name_at : name_at + L])
        tkey2 = _as_u64_keys(np.frombuffer(iface, np.uint8)[None, :])[0]
        other = (keys2[:, 0] != tkey2[0]) | (keys2[:, 1] != tkey2[1])
    m = s.shape[0]
    bus_code = np.zeros(m, np.int32)
    names = [iface.decode("utf-8", "replace")]
    oi = np.flatnonzero(other & ok)
    if oi.size:
        if L <= 8:
            okeys = np.zeros((oi.size, 2), _U64)
            okeys[:, 0] = key[oi]
        else:
            okeys = keys2[oi]
        codes, uniq = _name_groups(okeys, L)
        valid = np.array([_valid_name(u) for u in uniq])
        number = np.cumsum(valid).astype(np.int32)  # 1-based code among the valid names
        ok[oi] &= valid[codes]
        bus_code[oi] = number[codes]
        names += [u.decode("utf-8", "replace") for u, v in zip(uniq, valid, strict=True) if v]

    # CAN id: 3 digits (standard) or 8 (extended, flags in the top bits)
    w3 = rows[:, c - 1 : c + 3].view("<u4")[:, 0] & np.uint32(0xFFFFFF00)  # " XYZ" -> "0XYZ"
    w3 |= np.uint32(0x30)
    p3 = np.take(_HEXPAIR, w3.view(np.uint16)).reshape(m, 2)
    std_ok = ((p3.view(np.uint32)[:, 0] & 0xFF00FF00) == 0) & (p3[:, 0] <= 7)  # standard ids are 11 bits
    raw_id = (p3[:, 0].astype(np.uint32) << 8) | p3[:, 1]
    if ext.any():
        id8 = _hex_pairs(rows[:, c : c + 8])
        ok8 = (id8.view(np.uint64)[:, 0] & _U64(0xFF00FF00FF00FF00)) == 0
        id8 = id8.astype(np.uint32)
        raw_id = np.where(std, raw_id, (id8[:, 0] << 24) | (id8[:, 1] << 16) | (id8[:, 2] << 8) | id8[:, 3])
        ok &= np.where(std, std_ok, ok8)
    else:
        ok &= std_ok
    error = ext & ((raw_id & CAN_ERR_FLAG) != 0)

    # payload: [##<flags>] hex [_<dlc>] or R[<len>], then an optional " R"/" T" and "\r"
    ds = s + (c + 4) + 5 * ext
    first = np.where(ext, rows[:, c + 9], rows[:, c + 4])  # buf[ds]
    simple = (_HEXVAL[buf[e - 1]] < 16) & (_HEXVAL[first] < 16) & (buf[e - 2] != 95)
    de = e.copy()
    is_fd = np.zeros(m, bool)
    rtr_text = np.zeros(m, bool)
    has_dir = np.zeros(m, bool)
    tail = np.zeros(m, np.uint8)
    odd = np.flatnonzero(~simple & ok) if not simple.all() else np.zeros(0, np.intp)
    if odd.size:
        so_e, so_ds = e[odd], ds[odd]
        cend = so_e - (buf[so_e - 1] == 13)
        tl = buf[cend - 1] | 32
        hd = (buf[cend - 2] == 32) & ((tl == 114) | (tl == 116)) & (cend - 2 >= so_ds)
        d_end = cend - 2 * hd
        fd = (buf[so_ds] == 35) & (so_ds < d_end)
        okk = ~fd | ((_HEXVAL[buf[so_ds + 1]] < 16) & (so_ds + 2 <= d_end))
        so_ds = so_ds + 2 * fd
        plen = d_end - so_ds
        rt = ~fd & (plen >= 1) & ((buf[so_ds] | 32) == 114)
        okk &= ~rt | (plen == 1) | ((plen == 2) & (buf[so_ds + 1] - np.uint8(48) <= 8))
        ok[odd] &= okk
        de[odd], ds[odd], is_fd[odd], rtr_text[odd], has_dir[odd], tail[odd] = d_end, so_ds, fd, rt, hd, tl
    plen = de - ds
    remote = rtr_text | (ext & ~error & ((raw_id & CAN_RTR_FLAG) != 0))
    hex_len = plen
    if odd.size:  # the len8_dlc suffix "_<dlc>" (never on a simple line)
        d_end = de[odd]
        len8 = (~is_fd[odd] & ~remote[odd] & (plen[odd] == 18) & (buf[d_end - 2] == 95)
                & (_HEXVAL[buf[d_end - 1]] < 16))
        hex_len = plen.copy()
        hex_len[odd] -= 2 * len8
    nbytes = hex_len // 2
    ok &= remote | error | ((hex_len % 2 == 0) & (nbytes <= np.where(is_fd, 64, 8)))

    sel = slice(None) if ok.all() else np.flatnonzero(ok)
    kind = np.where(error[sel], 2, np.where(remote[sel], 1, 0)).astype(np.int8)
    res = _PassResult(
        idx=idx[sel],
        kind=kind,
        t_ns=t_ns[sel],
        can_id=np.where(ext[sel], raw_id[sel] & CAN_EFF_MASK, raw_id[sel]).astype(np.uint32),
        extended=ext[sel],
        fd=is_fd[sel],
        nbytes=nbytes[sel].astype(np.uint8),
        data_start=ds[sel],
        tx=has_dir[sel] & (tail[sel] == 116),
        bus_code=bus_code[sel],
        bus_names=names,
    )
    return res, ok


def _find_template(buf: np.ndarray, s: np.ndarray, e: np.ndarray, probe: int = 8):
    """Header layout of the first of the next `probe` lines that has one, and the lines without one."""
    hopeless = []
    for k in range(min(probe, s.shape[0])):
        m = _TEMPLATE_RE.match(buf[s[k] : e[k]].tobytes())
        if m:
            return (len(m.group(1)), len(m.group(2)), len(m.group(3)), m.group(4)), np.array(
                hopeless, np.int64
            )
        hopeless.append(k)
    return None, np.array(hopeless, np.int64)


def _decode_payloads(buf: np.ndarray, start: np.ndarray, nbytes: np.ndarray):
    """Decode each line's hex payload straight into Arrow binary-view slots.

    Returns (views, long_data, bad): `views` is (n, 16) uint8, one Arrow BinaryView per frame
    (length, then up to 12 bytes inline; longer payloads keep a 4-byte prefix and an offset into
    `long_data`), and `bad` flags lines whose payload is not hex. Works in blocks of 8 bytes (16 hex
    chars): one fixed-width gather and one table lookup per block, so a classic frame costs one block.
    """
    n = start.shape[0]
    nblk = (nbytes.astype(np.int64) + 7) // 8
    if n == 0 or int(nblk.max(initial=0)) == 0:
        views = np.zeros((n, 16), np.uint8)
        views[:, :4] = nbytes.astype("<i4").view(np.uint8).reshape(n, 4)
        return views, np.zeros(0, np.uint8), np.zeros(n, bool)
    single = int(nblk.max()) == 1
    if single:
        blk_pos = start
        remaining = nbytes.astype(np.intp)
    else:
        blk_line = np.repeat(np.arange(n), nblk)
        k = np.arange(blk_line.shape[0]) - (np.cumsum(nblk) - nblk)[blk_line]
        blk_pos = start[blk_line] + 16 * k
        remaining = np.minimum(nbytes[blk_line].astype(np.intp) - 8 * k, 8)
    vals = _hex_pairs(_rows(buf, blk_pos, 16))  # (blocks, 8) byte values, 0xFFxx where not hex
    pairs = vals.view(_U64)  # four values per word
    pairs &= np.take(_PAIR_KEEP, remaining, axis=0)  # drop the characters past each payload's end
    bad_blk = ((pairs[:, 0] | pairs[:, 1]) & _U64(0xFF00FF00FF00FF00)) != 0
    bytes8 = vals.astype(np.uint8)
    if single:  # every payload fits inline (<= 8 bytes): view = length, bytes 0..3 | bytes 4..7, 0
        word = bytes8.view(_U64)[:, 0]
        out = np.empty((n, 2), _U64)
        np.left_shift(word, _U64(32), out=out[:, 0])
        out[:, 0] |= nbytes.astype(_U64)
        np.right_shift(word, _U64(32), out=out[:, 1])
        bad = bad_blk
        if bad.any():
            out[bad] = 0
        return out.view(np.uint8).reshape(n, 16), np.zeros(0, np.uint8), bad
    mask = np.arange(8)[None, :] < remaining[:, None]
    views = np.zeros((n, 16), np.uint8)
    views[:, :4] = nbytes.astype("<i4").view(np.uint8).reshape(n, 4)
    bad = np.zeros(n, bool)
    bad[blk_line[bad_blk]] = True
    flat = bytes8[mask]  # all payloads concatenated
    off = np.cumsum(nbytes.astype(np.int64)) - nbytes
    padded = np.concatenate([flat, np.zeros(16, np.uint8)])
    inline = nbytes <= 12
    il = np.flatnonzero(inline)
    head = padded[off[il, None] + np.arange(12)[None, :]]
    head[np.arange(12)[None, :] >= nbytes[il, None].astype(np.int64)] = 0
    views[il, 4:16] = head
    lg = np.flatnonzero(~inline)
    views[lg, 4:8] = padded[off[lg, None] + np.arange(4)[None, :]]
    views[lg, 12:16] = off[lg].astype("<i4").view(np.uint8).reshape(-1, 4)  # buffer index (8:12) set later
    return views, flat, bad


@dataclass
class _Parsed:
    """Frames parsed from one chunk, in line order, plus what was counted instead of kept."""

    line: np.ndarray
    t_ns: np.ndarray
    bus_code: np.ndarray
    bus_names: list[str]
    can_id: np.ndarray
    extended: np.ndarray
    fd: np.ndarray
    dlc: np.ndarray
    views: np.ndarray  # (n, 16) Arrow binary views of the payloads
    long_data: np.ndarray  # bytes the views of payloads > 12 bytes point into
    remote: int = 0
    error: int = 0
    tx: int = 0
    residual: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def _parse_log_fast(chunk: _Chunk) -> _Parsed:
    """Parse every canonical candump log line of a chunk; lines it cannot vouch for become residual."""
    buf = chunk.buf
    starts, ends = chunk.line_start, chunk.line_end
    length = ends - starts
    blank = length == 0
    one = np.flatnonzero(length == 1)
    if one.size:
        blank[one] = buf[ends[one] - 1] == 13
    todo = np.flatnonzero(~blank) if blank.any() else np.arange(length.shape[0])
    residual = [np.zeros(0, np.int64)]
    passes: list[_PassResult] = []
    for _ in range(_MAX_TEMPLATES):
        if todo.size == 0:
            break
        everything = todo.size == starts.size  # todo is every line: no gathers needed
        s_todo, e_todo = (starts, ends) if everything else (starts[todo], ends[todo])
        tmpl, hopeless = _find_template(buf, s_todo, e_todo)
        if hopeless.size:
            residual.append(todo[hopeless])
            todo = np.delete(todo, hopeless)
            s_todo, e_todo = starts[todo], ends[todo]
        if tmpl is None:
            break
        res, ok = _template_pass(buf, todo, s_todo, e_todo, *tmpl)
        if not ok[0]:  # the template's own line failed a later check: set it aside so passes progress
            ok[0] = True
            residual.append(todo[:1])
        passes.append(res)
        todo = todo[~ok]
    residual.append(todo)

    # merge passes in line order
    names: dict[str, int] = {}
    fields: dict[str, np.ndarray] = {}
    attrs = ("idx", "kind", "t_ns", "can_id", "extended", "fd", "nbytes", "data_start", "tx")
    codes = []
    for p in passes:
        remap = np.array([names.setdefault(nm, len(names)) for nm in p.bus_names], np.int32)
        codes.append(remap[p.bus_code])
    if len(passes) == 1:
        fields = {a: getattr(passes[0], a) for a in attrs}
        fields["bus_code"] = codes[0]
    else:
        for a in attrs:
            fields[a] = np.concatenate([getattr(p, a) for p in passes]) if passes else np.zeros(0, np.int64)
        fields["bus_code"] = np.concatenate(codes) if codes else np.zeros(0, np.int32)
        order = np.argsort(fields["idx"], kind="stable")
        fields = {k: v[order] for k, v in fields.items()}
    kind = fields["kind"]
    keep = slice(None) if not kind.any() else np.flatnonzero(kind == 0)
    views, long_data, bad_hex = _decode_payloads(buf, fields["data_start"][keep], fields["nbytes"][keep])
    if bad_hex.any():  # rare: those lines go to the tolerant path (which will count them as bad)
        keep = np.flatnonzero(kind == 0)
        residual.append(fields["idx"][keep[bad_hex]])
        keep = keep[~bad_hex]
        views, long_data, _ = _decode_payloads(buf, fields["data_start"][keep], fields["nbytes"][keep])
    res_idx = np.concatenate(residual)
    res_idx.sort()
    return _Parsed(
        line=fields["idx"][keep] + chunk.first_line,
        t_ns=fields["t_ns"][keep],
        bus_code=fields["bus_code"][keep],
        bus_names=list(names),
        can_id=fields["can_id"][keep],
        extended=fields["extended"][keep].astype(bool, copy=False),
        fd=fields["fd"][keep].astype(bool, copy=False),
        dlc=fields["nbytes"][keep].astype(np.uint8, copy=False),
        views=views,
        long_data=long_data,
        remote=int((kind == 1).sum()),
        error=int((kind == 2).sum()),
        tx=int(fields["tx"][keep].sum()),
        residual=res_idx,
    )
