"""Differential test: pipeline.dbc's vectorised decoder against cantools' decode_message on random DBCs.

Hypothesis builds random cantools Messages (both byte orders, lengths 1..64, signed, float32/64, integer and
non-integer scale/offset, value tables, simple/extended/nested multiplexing, extended ids, CAN FD lengths),
dumps them to DBC text, reloads them with cantools, and decodes many random payloads per DBC with both.
Every value must be identical: same Python type class (int vs float), same bits for floats, NaN where
cantools gives NaN, null exactly where cantools leaves a multiplexed signal out.
"""

from __future__ import annotations

import math
import struct
from decimal import Decimal

import cantools
import numpy as np
import polars as pl
from cantools.database.can import Database, Message, Signal
from cantools.database.conversion import BaseConversion
from cantools.database.errors import DecodeError
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.dbc import compile_message, decode_frames

CLASSIC = [1, 2, 3, 4, 5, 6, 7, 8]
FD = [12, 16, 20, 24, 32, 48, 64]
LENGTHS = st.one_of(st.integers(1, 64), st.sampled_from([1, 8, 16, 32, 63, 64, 64]))
SCALES = st.one_of(
    st.just((1, 0)),
    st.tuples(st.integers(-7, 9).filter(lambda x: x != 0), st.integers(-(10**6), 10**6)),  # int/int
    st.tuples(st.sampled_from([0.1, 0.01, 0.03125, 1 / 3, 0.5, 2.0, -0.25, 1e-5, 123.456]),
              st.sampled_from([0, 0.0, -40, -40.5, 0.1, 1e6, -273.15])),
    st.tuples(st.floats(-1e3, 1e3, allow_nan=False).filter(lambda x: x != 0),
              st.floats(-1e6, 1e6, allow_nan=False)),
    st.tuples(st.integers(2, 5), st.sampled_from([0.5, -0.125, 1e-3])),  # int scale, float offset
    st.tuples(st.just(1.0), st.just(0.0)),
)


def _bits(pos: int, length: int, big: bool) -> set[int]:
    """Physical bit ids (byte*8 + bit-in-byte, LSB=0) a signal covers; pos = LE start or BE network start."""
    if big:
        return {8 * (q // 8) + 7 - q % 8 for q in range(pos, pos + length)}
    return set(range(pos, pos + length))


@st.composite
def signal_spec(draw, name: str, nbits: int, taken: set[int], *, mux: bool = False):
    """A cantools Signal placed on free bits (None when the drawn position collides)."""
    big = draw(st.booleans())
    is_float = not mux and draw(st.integers(0, 5)) == 0
    if is_float:
        length = draw(st.sampled_from([32, 64]))
    elif mux:
        length = draw(st.integers(1, 6))
    else:
        length = draw(LENGTHS)
    if length > nbits:
        return None
    pos = draw(st.integers(0, nbits - length))
    bits = _bits(pos, length, big)
    if bits & taken:
        return None
    scale, offset = (1, 0) if mux and draw(st.booleans()) else draw(SCALES)
    choices = None
    if draw(st.integers(0, 4)) == 0 and not is_float:
        choices = {v: f"V{v}"
                   for v in draw(st.sets(st.integers(0, min(2**length - 1, 20)), min_size=1, max_size=4))}
    start = 8 * (pos // 8) + 7 - pos % 8 if big else pos
    sig = Signal(
        name,
        start,
        length,
        byte_order="big_endian" if big else "little_endian",
        is_signed=(not mux and not is_float and draw(st.booleans())),
        conversion=BaseConversion.factory(scale=scale, offset=offset, choices=choices, is_float=is_float),
        unit=draw(st.sampled_from([None, "m/s", "deg", "bar"])),
        is_multiplexer=mux,
    )
    return sig, bits


@st.composite
def message_spec(draw):
    fd = draw(st.integers(0, 3)) == 0
    length = draw(st.sampled_from(FD if fd else CLASSIC))
    nbits = 8 * length
    extended = draw(st.booleans())
    frame_id = draw(st.integers(0, 2**29 - 1 if extended else 2**11 - 1))
    kind = draw(st.sampled_from(["none", "none", "simple", "extended", "nested"]))
    root: set[int] = set()
    signals: list[Signal] = []
    counter = iter(range(1000))

    def add(taken: set[int], **kw) -> tuple[Signal, set[int]] | None:
        got = draw(signal_spec(f"S{next(counter)}", nbits, taken, **kw))
        if got is not None:
            signals.append(got[0])
            taken |= got[1]
        return got

    for _ in range(draw(st.integers(0 if kind != "none" else 1, 6))):
        add(root)
    # (multiplexer name, its ids, the branches it sits in); its children avoid the root and those branches
    muxes: list[tuple[str, list[int], list[tuple[str, int]]]] = []
    if kind != "none":
        m = add(root, mux=True)
        if m is not None:
            ids = sorted(draw(st.sets(st.integers(0, 2 ** m[0].length - 1), min_size=1, max_size=4)))
            muxes.append((m[0].name, ids, []))
    branch_bits: dict[tuple[str, int], set[int]] = {}
    while muxes:
        mname, ids, parents = muxes.pop(0)
        above = set(root).union(*(branch_bits[p] for p in parents))
        for _ in range(draw(st.integers(1, 6))):
            if kind == "simple":
                sel = [draw(st.sampled_from(ids))]
            else:
                sel = sorted(draw(st.sets(st.sampled_from(ids), min_size=1, max_size=len(ids))))
            taken = set(above).union(*(branch_bits.get((mname, k), set()) for k in sel))
            nested = kind == "nested" and mname == signals_mux_root(signals) and draw(st.booleans())
            got = draw(signal_spec(f"S{next(counter)}", nbits, taken, mux=nested))
            if got is None:
                continue
            sig, bits = got
            sig.multiplexer_ids = sel
            sig.multiplexer_signal = mname
            signals.append(sig)
            for k in sel:
                branch_bits.setdefault((mname, k), set()).update(bits)
            if nested:
                sub_ids = sorted(draw(st.sets(st.integers(0, 2**sig.length - 1), min_size=1, max_size=3)))
                muxes.append((sig.name, sub_ids, [(mname, k) for k in sel]))
        # cantools checks a multiplexer's sibling signals against all of its branches together
        below = set().union(*(b for (m, _), b in branch_bits.items() if m == mname))
        for p in parents:
            branch_bits[p] |= below
    if not signals:
        return None
    try:
        return Message(frame_id, f"MSG_{frame_id:X}", length, signals, is_extended_frame=extended, is_fd=fd)
    except cantools.database.errors.Error:  # a layout cantools' strict check rejects: counted, not tested
        TOTAL["rejected"] += 1
        return None


def signals_mux_root(signals: list[Signal]) -> str | None:
    return next((s.name for s in signals if s.is_multiplexer and s.multiplexer_signal is None), None)


def _set_field(payload: bytearray, sig: Signal, value: int) -> None:
    """Write an unsigned field into a payload by plain Python int arithmetic (independent of the decoder)."""
    n = len(payload)
    value &= (1 << sig.length) - 1
    if sig.byte_order == "little_endian":
        x = int.from_bytes(payload, "little")
        mask = ((1 << sig.length) - 1) << sig.start
        x = (x & ~mask) | (value << sig.start)
        payload[:] = x.to_bytes(n, "little")
    else:
        pos = 8 * (sig.start // 8) + 7 - sig.start % 8
        sh = 8 * n - pos - sig.length
        x = int.from_bytes(payload, "big")
        mask = ((1 << sig.length) - 1) << sh
        x = (x & ~mask) | (value << sh)
        payload[:] = x.to_bytes(n, "big")


def _payloads(msg: Message, rng: np.random.Generator, count: int) -> list[bytes]:
    L = msg.length
    muxers = [s for s in msg.signals if s.is_multiplexer]
    valid = {m.name: sorted({k for s in msg.signals if s.multiplexer_signal == m.name
                             for k in (s.multiplexer_ids or [])}
                            | set((m.choices or {}).keys())) for m in muxers}
    out = [bytes(L), b"\xff" * L]
    for i in range(count):
        p = bytearray(rng.integers(0, 256, L, dtype=np.uint8).tobytes())
        if i % 7 == 3:  # NaN/inf patterns and extremes for float signals
            p = bytearray(rng.choice([0x00, 0x7F, 0x80, 0xFF], L).astype(np.uint8).tobytes())
        for m in muxers:
            if valid[m.name] and rng.random() < 0.85:
                _set_field(p, m, int(rng.choice(valid[m.name])))
        out.append(bytes(p))
    return out


def _same(ref, got) -> bool:
    if isinstance(ref, float):
        if not isinstance(got, float):
            return False
        if math.isnan(ref):
            return math.isnan(got)
        return struct.pack(">d", ref) == struct.pack(">d", got)
    if isinstance(ref, int):
        return isinstance(got, (int, Decimal)) and not isinstance(got, bool) and got == ref
    return False


def compare(db: Database, msg: Message, payloads: list[bytes], *, allow_truncated: bool = False,
            strict: bool = True) -> int:
    """Decode payloads with pipeline.dbc and cantools; assert equality; return the number of values compared.

    `strict`: the DBC passed cantools' strict checks, so every refusal by cantools must be an unknown
    multiplexer value (lenient DBCs may also hold messages cantools cannot unpack at all).
    """
    n = len(payloads)
    ext = msg.is_extended_frame
    frames = pl.DataFrame(
        {
            "t_ns": np.arange(n, dtype=np.int64) * 1000,
            "bus": ["can0"] * n,
            "id": np.full(n, msg.frame_id, dtype=np.uint32),
            "extended": [ext] * n,
            "fd": [msg.is_fd] * n,
            "dlc": np.array([len(p) for p in payloads], dtype=np.uint8),
            "data": payloads,
        },
        schema_overrides={"data": pl.Binary},
    )
    res = decode_frames(frames, db, allow_truncated=allow_truncated)
    table = res.tables[msg.name]
    counts = res.counts[msg.name]
    rows = table.to_dicts()
    expected_rows = [p for p in payloads if allow_truncated or len(p) >= msg.length]
    assert len(rows) == len(expected_rows) == counts.decoded
    assert counts.short == sum(len(p) < msg.length for p in payloads)
    assert counts.long == sum(len(p) > msg.length for p in payloads)
    columns = {s.name: s.name for s in msg.signals}
    compared = mux_errors = 0
    for row, data in zip(rows, expected_rows, strict=True):
        try:
            ref = db.decode_message(msg.frame_id, data, decode_choices=False, scaling=True,
                                    allow_truncated=allow_truncated, force_extended_id=ext)
        except (DecodeError, ValueError):
            mux_errors += 1  # cantools refuses: unknown multiplexer value
            continue
        for name, col in columns.items():
            if name in ref:
                assert _same(ref[name], row[col]), (
                    f"{msg.name}.{name} payload={data.hex()} cantools={ref[name]!r} n2c={row[col]!r}")
                compared += 1
            else:
                assert row[col] is None, (f"{msg.name}.{name} payload={data.hex()}: cantools omits it, "
                                          f"n2c={row[col]!r}")
    if strict:
        assert counts.mux_unknown == mux_errors
        assert counts.cantools_undecodable == 0
    return compared


TOTAL = {"values": 0, "messages": 0, "nested": 0, "extended_mux": 0, "span9": 0, "exact_int_beyond_64": 0,
         "python_arith": 0, "float": 0, "rejected": 0}  # this run's coverage, reset by the test that uses it


def _one_random_dbc(msg: Message | None, seed: int) -> None:
    if msg is None:
        return
    text = Database([msg]).as_dbc_string()
    db = cantools.database.load_string(text, database_format="dbc", strict=True)  # the DBC path, reloaded
    (reloaded,) = db.messages
    rng = np.random.default_rng(seed)
    payloads = _payloads(reloaded, rng, 150)
    # DLC mismatches: longer frames decode like cantools (prefix); shorter ones are dropped and counted.
    L = reloaded.length
    payloads += [p + bytes(rng.integers(0, 256, 3, dtype=np.uint8)) for p in payloads[2:6]]
    payloads += [p[: int(rng.integers(0, L))] for p in payloads[6:9]]
    TOTAL["values"] += compare(db, reloaded, payloads)
    TOTAL["values"] += compare(db, reloaded, payloads[-8:], allow_truncated=True)
    TOTAL["messages"] += 1
    plan = compile_message(reloaded)
    TOTAL["span9"] += any(s.spans9 for s in plan.signals)
    TOTAL["nested"] += any(s.is_multiplexer and s.multiplexer_signal for s in reloaded.signals)
    TOTAL["extended_mux"] += any(len(s.multiplexer_ids or []) > 1 for s in reloaded.signals)
    TOTAL["exact_int_beyond_64"] += any(s.dtype == "Decimal" for s in plan.signals)
    TOTAL["python_arith"] += any(not s.exact_numpy for s in plan.signals)
    TOTAL["float"] += any(s.float_bits for s in plan.signals)


# derandomize: the same 400 examples on every run and every xdist worker, so the coverage below is fixed
_random_dbcs_match_cantools = settings(
    max_examples=400, deadline=None, derandomize=True, database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large],
)(given(message_spec(), st.integers(0, 2**32 - 1))(_one_random_dbc))


def test_random_dbc_matches_cantools_and_covers_the_hard_cases() -> None:
    """Every value of 400 random DBCs equals cantools'; and that same run (counted here, not by another
    test) really exercised the hard cases: nested and extended multiplexing, fields over 9 bytes."""
    TOTAL.update(dict.fromkeys(TOTAL, 0))
    _random_dbcs_match_cantools()
    assert TOTAL["values"] > 50_000 and TOTAL["rejected"] < 0.05 * TOTAL["messages"], TOTAL
    assert TOTAL["nested"] > 0 and TOTAL["extended_mux"] > 0 and TOTAL["span9"] > 0, TOTAL
