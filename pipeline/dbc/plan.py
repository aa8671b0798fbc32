"""Compile a cantools Message into a vectorised decode plan that reproduces cantools' decode exactly.

What the plan mirrors (cantools 39+ ``Message.decode`` with ``decode_choices=False, scaling=True``):
  * bit layout: little-endian signals read bits ``start .. start+length-1`` of the payload taken as one
    little-endian integer; big-endian (Motorola) signals use cantools' start-bit convention (``start`` is
    the MSB in sawtooth numbering) and read ``length`` bits in network order from
    ``8*(start//8) + 7 - start%8``. Any length 1..64; an unaligned 64-bit signal spans 9 bytes.
  * raw values: two's complement for signed integers, IEEE 754 half/single/double for SIG_VALTYPE_.
  * scaling: the same conversion class cantools picks (identity, integer linear, float linear) and the
    same Python operation ``raw * scale + offset`` with the same operand types, so results agree to the bit.
  * multiplexing: cantools' codec tree (simple ``M``/``mN`` and extended ``SG_MUL_VAL_``, nested
    multiplexers); a multiplexer selects a branch by ``int(scaled value)``; multiplexer choices count as
    valid ids even without child signals.
  * cantools' formats per codec node: where cantools cannot unpack a node (overlapping signals or signals
    past the message length in a DBC loaded with strict=False) the node is flagged ``cantools_ok=False``;
    the decoder still reads each such signal at its declared position and counts the frames.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pipeline.dbc.errors import DbcError
from pipeline.dbc.ids import j1939_pgn
from pipeline.dbc.rules import network_start

if TYPE_CHECKING:  # cantools is imported where a plan is compiled, not to use one (see pipeline.dbc.cache)
    from cantools.database.can import Message, Signal
    from cantools.database.conversion import BaseConversion


RESERVED_COLUMNS = ("t_ns", "bus", "j1939_sa")
INT64_MIN, INT64_MAX, UINT64_MAX = -(2**63), 2**63 - 1, 2**64 - 1
DECIMAL_DIGITS = 38


@dataclass(frozen=True, eq=False)
class SignalPlan:
    """How to pull one signal out of a uint8 payload matrix and scale it exactly like cantools.

    ``conversion`` is 'identity' (cantools returns the raw value), 'int_linear' (Python int arithmetic) or
    'float_linear' (Python float arithmetic). ``dtype`` is the output column type: 'Int64', 'UInt64',
    'Float64' or 'Decimal' (exact integers beyond 64 bits). ``exact_numpy`` False means the value is
    computed with numpy object arrays (Python arithmetic) because 64-bit numpy arithmetic would not be exact.
    """

    name: str
    column: str
    start: int
    length: int
    big_endian: bool
    signed: bool
    float_bits: int
    conversion: str
    scale: int | float
    offset: int | float
    window: int
    shift: int
    spans9: bool
    need_bits: int
    dtype: str
    exact_numpy: bool
    is_multiplexer: bool
    unit: str
    comment: str | None
    choices: dict[int, str]
    minimum: float | None
    maximum: float | None


@dataclass(frozen=True, eq=False)
class MuxPlan:
    """A multiplexer inside a codec node: which multiplexer values select which child node."""

    signal: int
    branches: tuple[tuple[tuple[int, ...], CodecPlan], ...]
    valid_ids: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class CodecPlan:
    """One node of cantools' codec tree: signals decoded together, and the multiplexers below them."""

    signals: tuple[int, ...]
    cantools_ok: bool
    muxes: tuple[MuxPlan, ...] = ()


@dataclass(frozen=True, eq=False)
class MessagePlan:
    """Everything needed to decode one DBC message from a payload matrix of ``width`` bytes per frame."""

    name: str
    frame_id: int
    extended: bool
    length: int
    is_fd: bool
    signals: tuple[SignalPlan, ...]
    root: CodecPlan
    width: int
    warnings: tuple[str, ...] = ()
    comment: str | None = None
    senders: tuple[str, ...] = ()
    cycle_time_ms: int | None = None
    multiplexed: bool = False
    all_cantools_ok: bool = True

    @property
    def pgn(self) -> int:
        """J1939 parameter group number of the frame id (priority and source address stripped)."""
        return j1939_pgn(self.frame_id)

    def choices(self) -> dict[str, dict[int, str]]:
        """Column -> {raw value: label} for every signal with a value table (VAL_)."""
        return {s.column: dict(s.choices) for s in self.signals if s.choices}

    def describe(self) -> dict[str, Any]:
        """A JSON-ready description of the message and its signals (for `n2c inspect`)."""
        return {
            "name": self.name,
            "frame_id": self.frame_id,
            "frame_id_hex": f"0x{self.frame_id:X}",
            "extended": self.extended,
            "length": self.length,
            "fd": self.is_fd,
            "multiplexed": self.multiplexed,
            "senders": list(self.senders),
            "cycle_time_ms": self.cycle_time_ms,
            "comment": self.comment,
            "warnings": list(self.warnings),
            "signals": [
                {
                    "name": s.name,
                    "column": s.column,
                    "start": s.start,
                    "length": s.length,
                    "byte_order": "big_endian" if s.big_endian else "little_endian",
                    "signed": s.signed,
                    "float_bits": s.float_bits,
                    "scale": s.scale,
                    "offset": s.offset,
                    "unit": s.unit,
                    "dtype": s.dtype,
                    "minimum": s.minimum,
                    "maximum": s.maximum,
                    "multiplexer": s.is_multiplexer,
                    "choices": {str(k): v for k, v in s.choices.items()},
                    "comment": s.comment,
                }
                for s in self.signals
            ],
        }


def _scalar_conversion(signal: Signal) -> BaseConversion:
    """The conversion cantools applies with decode_choices=False (a value table's inner conversion)."""
    from cantools.database.conversion import BaseConversion, NamedSignalConversion

    conv = signal.conversion
    if isinstance(conv, NamedSignalConversion):
        return BaseConversion.factory(scale=conv.scale, offset=conv.offset, choices=None,
                                      is_float=conv.is_float)
    return conv


def _raw_range(length: int, signed: bool) -> tuple[int, int]:
    if signed:
        return -(2 ** (length - 1)), 2 ** (length - 1) - 1
    return 0, 2**length - 1


def _affine_range(lo: int, hi: int, scale: int, offset: int) -> tuple[int, int]:
    a, b = lo * scale + offset, hi * scale + offset
    return min(a, b), max(a, b)


def _int_dtype(lo: int, hi: int) -> str | None:
    if lo >= INT64_MIN and hi <= INT64_MAX:
        return "Int64"
    if lo >= 0 and hi <= UINT64_MAX:
        return "UInt64"
    return None


def _value_type(signal: Signal,
                float_bits: int) -> tuple[str, str, int | float, int | float, bool, str | None]:
    """(conversion kind, dtype, scale, offset, exact_numpy, warning) replicating cantools' arithmetic."""
    from cantools.database.conversion import IdentityConversion, LinearIntegerConversion

    conv = _scalar_conversion(signal)
    scale, offset = conv.scale, conv.offset
    lo, hi = _raw_range(signal.length, bool(signal.is_signed))
    if isinstance(conv, IdentityConversion):
        if float_bits:
            return "identity", "Float64", 1, 0, True, None
        return ("identity", ("UInt64" if not signal.is_signed and signal.length == 64 else "Int64"),
                1, 0, True, None)
    if isinstance(conv, LinearIntegerConversion):
        vlo, vhi = _affine_range(lo, hi, int(scale), int(offset))
        dt = _int_dtype(vlo, vhi)
        if dt is not None:
            return "int_linear", dt, int(scale), int(offset), True, None
        if max(abs(vlo), abs(vhi)) < 10**DECIMAL_DIGITS:
            return "int_linear", "Decimal", int(scale), int(offset), False, None
        return ("int_linear", "Float64", int(scale), int(offset), False,
                f"signal {signal.name}: integer values up to {vhi} exceed 38 digits; "
                "stored as float64 (inexact)")
    # LinearConversion: cantools evaluates raw * scale + offset in Python;
    # ints only stay exact in the product.
    if not float_bits and isinstance(scale, int):
        plo, phi = _affine_range(lo, hi, scale, 0)
        return "float_linear", "Float64", scale, offset, _int_dtype(plo, phi) is not None, None
    return "float_linear", "Float64", scale, offset, True, None


def _window(first: int, last: int, width: int) -> int:
    return first if last - first >= 8 else min(first, width - 8)


def _compile_signal(signal: Signal, column: str, width: int) -> tuple[SignalPlan | None, str | None]:
    length = int(signal.length)
    conv = signal.conversion
    float_bits = 0
    if conv.is_float:
        if length not in (16, 32, 64):
            return None, (f"signal {signal.name}: float of {length} bits is not IEEE 754 "
                          "half/single/double; skipped")
        float_bits = length
    if not 1 <= length <= 64:
        return None, f"signal {signal.name}: length {length} outside 1..64 bits; skipped"
    big = signal.byte_order == "big_endian"
    pos = network_start(signal)
    first, last = pos // 8, (pos + length - 1) // 8
    window = _window(first, last, width)
    kind, dtype, scale, offset, exact, warning = _value_type(signal, float_bits)
    choices = {int(k): str(v) for k, v in (signal.choices or {}).items()}
    plan = SignalPlan(
        name=signal.name,
        column=column,
        start=int(signal.start),
        length=length,
        big_endian=big,
        signed=bool(signal.is_signed),
        float_bits=float_bits,
        conversion=kind,
        scale=scale,
        offset=offset,
        window=window,
        shift=pos - 8 * window,
        spans9=last - first == 8,
        need_bits=pos + length,
        dtype=dtype,
        exact_numpy=exact,
        is_multiplexer=bool(signal.is_multiplexer),
        unit=signal.unit or "",
        comment=signal.comment,
        choices=choices,
        minimum=signal.minimum,
        maximum=signal.maximum,
    )
    return plan, warning


def _cantools_can_unpack(signals: list[Signal], length: int) -> bool:
    """Whether cantools' bitstruct formats for one codec node unpack a payload of `length` bytes."""
    from cantools.database.utils import create_encode_decode_formats

    try:
        formats = create_encode_decode_formats(signals, length)
        data = bytes(length)
        formats.big_endian.unpack(data)
        formats.little_endian.unpack(data[::-1])
    except Exception:
        return False
    return True


def _column_names(signals: Iterable[Signal]) -> tuple[list[str], list[str]]:
    names: list[str] = []
    warnings: list[str] = []
    taken = set(RESERVED_COLUMNS)
    for s in signals:
        col = s.name
        if col in taken:
            base = f"{s.name}_signal" if s.name in RESERVED_COLUMNS else s.name
            k = 2
            col = base if base not in taken else f"{base}_{k}"
            while col in taken:
                k += 1
                col = f"{base}_{k}"
            warnings.append(f"signal {s.name}: column name taken, written as {col!r}")
        taken.add(col)
        names.append(col)
    return names, warnings


def compile_message(msg: Message) -> MessagePlan:
    """Compile a cantools Message into a MessagePlan (bit windows, conversions, codec/multiplex tree)."""
    if msg.is_container:
        raise DbcError(f"message {msg.name}: container messages (AUTOSAR PDUs) are not supported")
    signals: list[Signal] = list(msg.signals)
    length = int(msg.length)
    width = max(8, length, *(((network_start(s) + max(int(s.length), 1) - 1) // 8 + 1) for s in signals))
    columns, warnings = _column_names(signals)

    plans: list[SignalPlan] = []
    index_of: dict[int, int] = {}  # position in msg.signals -> position in plans
    for i, (s, col) in enumerate(zip(signals, columns, strict=True)):
        p, w = _compile_signal(s, col, width)
        if w:
            warnings.append(w)
        if p is not None:
            index_of[i] = len(plans)
            plans.append(p)

    mux_cache: dict[str, MuxPlan | None] = {}
    all_ok = [True]
    calls: dict[str, Any] = {}  # node <-> mux recursion

    def node(members: list[int], stack: tuple[str, ...]) -> CodecPlan:
        ok = _cantools_can_unpack([signals[i] for i in members], length)
        all_ok[0] &= ok
        muxes = []
        for i in members:
            if signals[i].is_multiplexer and i in index_of:
                mp = calls["mux"](i, stack)
                if mp is not None:
                    muxes.append(mp)
        return CodecPlan(signals=tuple(index_of[i] for i in members if i in index_of), cantools_ok=ok,
                         muxes=tuple(muxes))

    def mux(i: int, stack: tuple[str, ...]) -> MuxPlan | None:
        name = signals[i].name
        if name in stack:
            raise DbcError(f"message {msg.name}: multiplexer {name} is its own ancestor")
        if name in mux_cache:
            return mux_cache[name]
        children = [j for j, s in enumerate(signals) if s.multiplexer_signal == name]
        child_ids = {j: set(signals[j].multiplexer_ids) for j in children
                     if signals[j].multiplexer_ids is not None}
        ids: set[int] = set().union(*child_ids.values()) if child_ids else set()
        if signals[i].conversion.choices:
            ids.update(int(k) for k in signals[i].conversion.choices)
        if not ids:
            mux_cache[name] = None
            return None
        groups: dict[tuple[int, ...], list[int]] = {}
        for k in sorted(ids):
            groups.setdefault(tuple(j for j in children if k in child_ids.get(j, ())), []).append(k)
        branches = tuple((tuple(k), calls["node"](list(members), (*stack, name)))
                         for members, k in groups.items())
        plan = MuxPlan(signal=index_of[i], branches=branches, valid_ids=tuple(sorted(ids)))
        mux_cache[name] = plan
        return plan

    calls.update(node=node, mux=mux)
    root = node([i for i, s in enumerate(signals) if s.multiplexer_signal is None], ())
    # the two closures reach each other through `calls`: break that cycle for reference counting
    calls.clear()
    if not all_ok[0]:
        warnings.append(
            "cantools cannot decode some frames of this message (overlapping signals or signals past its "
            f"{length}-byte length); those signals are read at their declared bit positions instead"
        )
    return MessagePlan(
        name=msg.name,
        frame_id=int(msg.frame_id),
        extended=bool(msg.is_extended_frame),
        length=length,
        is_fd=bool(msg.is_fd),
        signals=tuple(plans),
        root=root,
        width=width,
        warnings=tuple(f"message {msg.name}: {w}" for w in warnings),
        comment=msg.comment,
        senders=tuple(msg.senders or ()),
        cycle_time_ms=msg.cycle_time,
        multiplexed=any(m is not None for m in mux_cache.values()),
        all_cantools_ok=all_ok[0],
    )
