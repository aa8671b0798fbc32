"""The CAN rules a DBC carries for n2c, defined once: message roles, checksums, counters and bit layout.

Like opendbc's `dbc.py` next to its packer and parser: the simulator's encoder (`pipeline.sim.can_encode`)
fills these fields, the quality report (`pipeline.quality.can`) checks them, and both read them from here.

Roles (DBC attributes, docs/vehicle-map.md):

  N2cBus       message   the bus the message lives on (`message_bus`)
  N2cRole      signal    "counter": rolling counter, +1 per frame, wrapping at `counter_modulus`;
                         "checksum": computed over the message's bytes with that field zeroed, with the
                         algorithm of the message's N2cChecksum (`CHECKSUMS`); "magic": a constant
                         (DBC min == max; any signal with min == max counts); "data" (the default)
  N2cChecksum  message   the checksum algorithm: a key of `CHECKSUMS`

A checksum signal whose DBC comment contains the word ASSUMPTION has an unverified algorithm
(`checksum_assumed`): the quality report counts its failures apart.

Bit layout (cantools' conventions): a little-endian signal holds bits start .. start+length-1 of the
payload read as one little-endian integer; a big-endian (Motorola) signal's `start` is its MSB in
sawtooth numbering, and its bits run down the payload in network order from `network_start`.

Imports numpy only (no cantools): a signal or message is anything with cantools' attributes.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

ROLE_ATTRIBUTE = "N2cRole"
CHECKSUM_ATTRIBUTE = "N2cChecksum"
BUS_ATTRIBUTE = "N2cBus"
ASSUMPTION_MARK = re.compile(r"\bASSUMPTION\b")  # in a checksum signal's comment: algorithm unverified


class RoleError(ValueError):
    """A message whose n2c roles cannot be used (two counters, a checksum without an algorithm, ...)."""


# ----------------------------------------------------------------------------------------------------
# checksums (vectorised over a (frames, bytes) uint8 matrix whose checksum field is zero)
# ----------------------------------------------------------------------------------------------------


def checksum_hyundai_nibble_sum(payload: np.ndarray) -> np.ndarray:
    """Hyundai/Kia 4-bit checksum: (16 - sum of all nibbles mod 16) mod 16 (comma.ai panda)."""
    p = payload.astype(np.uint32)
    s = ((p & 0x0F) + (p >> 4)).sum(axis=1)
    return ((16 - (s % 16)) % 16).astype(np.uint64)


def checksum_sum8(payload: np.ndarray) -> np.ndarray:
    """8-bit sum of all payload bytes mod 256 (openpilot create_mdps12)."""
    return (payload.astype(np.uint32).sum(axis=1) % 256).astype(np.uint64)


# algorithm name (DBC attribute N2cChecksum) -> (function, checksum field width in bits)
CHECKSUMS: dict[str, tuple[Callable[[np.ndarray], np.ndarray], int]] = {
    "hyundai_nibble_sum": (checksum_hyundai_nibble_sum, 4),
    "sum8": (checksum_sum8, 8),
}


# ----------------------------------------------------------------------------------------------------
# roles from the DBC
# ----------------------------------------------------------------------------------------------------


def _attr(obj: Any, name: str) -> str | None:
    dbc = getattr(obj, "dbc", None)
    if dbc is None or name not in dbc.attributes:
        return None
    value = dbc.attributes[name].value
    return str(value) if value not in (None, "") else None


@dataclass(frozen=True)
class MessageRoles:
    """The fields of one message that follow a rule: counter, checksum (+ algorithm), constants."""

    counter: str | None
    checksum: str | None
    checksum_algorithm: str | None
    constants: dict[str, float]


def message_roles(message: Any) -> MessageRoles:
    """The n2c roles (counter / checksum / magic constant) of a cantools message, from its DBC attributes.

    Raises RoleError for a message whose roles contradict each other or name an unknown algorithm.
    """
    counter = checksum = None
    constants: dict[str, float] = {}
    for s in message.signals:
        role = _attr(s, ROLE_ATTRIBUTE) or "data"
        if role == "counter":
            if counter is not None:
                raise RoleError(f"message {message.name}: two counter signals ({counter}, {s.name})")
            counter = s.name
        elif role == "checksum":
            if checksum is not None:
                raise RoleError(f"message {message.name}: two checksum signals ({checksum}, {s.name})")
            checksum = s.name
        elif role == "magic" or (s.minimum is not None and s.minimum == s.maximum):
            if s.minimum is None or s.minimum != s.maximum:
                raise RoleError(f"message {message.name}: magic signal {s.name} needs DBC min == max")
            constants[s.name] = float(s.minimum)
        elif role != "data":
            raise RoleError(f"message {message.name}: signal {s.name} has unknown {ROLE_ATTRIBUTE} {role!r}")
    algorithm = _attr(message, CHECKSUM_ATTRIBUTE)
    if checksum is not None:
        if algorithm is None:
            raise RoleError(f"message {message.name}: checksum signal {checksum} but no {CHECKSUM_ATTRIBUTE}")
        if algorithm not in CHECKSUMS:
            raise RoleError(
                f"message {message.name}: unknown checksum algorithm {algorithm!r}; "
                f"known: {', '.join(CHECKSUMS)}"
            )
        width = CHECKSUMS[algorithm][1]
        length = message.get_signal_by_name(checksum).length
        if length != width:
            raise RoleError(f"message {message.name}: {algorithm} needs a {width}-bit field, "
                            f"{checksum} has {length}")
    return MessageRoles(counter, checksum, algorithm if checksum is not None else None, constants)


def message_bus(message: Any) -> str | None:
    """The bus the DBC assigns to a message (attribute N2cBus), or None."""
    return _attr(message, BUS_ATTRIBUTE)


def checksum_assumed(signal: Any) -> bool:
    """Whether a checksum signal's algorithm is an assumption (its DBC comment says ASSUMPTION)."""
    return bool(ASSUMPTION_MARK.search(signal.comment or ""))


def counter_modulus(signal: Any) -> int:
    """Where a counter's raw value wraps: the raw value of its DBC maximum + 1, else 2**length."""
    if signal.maximum is not None:
        return int(round((signal.maximum - signal.offset) / signal.scale)) + 1
    return 1 << signal.length


def constant_raw(signal: Any, value: float) -> int:
    """The raw field of a constant (magic) signal: round((value - offset) / scale), masked to the field."""
    raw = int(round((value - signal.offset) / signal.scale))
    return raw & ((1 << int(signal.length)) - 1)


# ----------------------------------------------------------------------------------------------------
# bit layout
# ----------------------------------------------------------------------------------------------------


def raw_limits(signal: Any) -> tuple[int, int]:
    """The raw integer range of a signal's field: two's complement if signed."""
    n = signal.length
    return (-(1 << (n - 1)), (1 << (n - 1)) - 1) if signal.is_signed else (0, (1 << n) - 1)


def network_start(signal: Any) -> int:
    """Bit position of a signal's first bit: the little-endian sawtooth start, or the big-endian MSB
    in network order (bit 0 = the MSB of byte 0), cantools' convention."""
    if signal.byte_order == "big_endian":
        return 8 * (signal.start // 8) + (7 - signal.start % 8)
    return signal.start


def motorola_lsb(signal: Any, length: int) -> int:
    """Bit of the big-endian frame integer (8 * length bits) that holds a Motorola signal's raw LSB."""
    return 8 * length - network_start(signal) - signal.length


def byte_shifts(signal: Any, length: int) -> list[tuple[int, int]]:
    """(payload byte, shift) pairs of a signal in a `length`-byte frame: byte |= (raw >> shift) & 0xFF
    for shift >= 0, else (raw << -shift)."""
    if signal.byte_order == "little_endian":
        lsb = signal.start  # bit of the little-endian payload integer holding the raw LSB
        first, last = lsb // 8, (lsb + signal.length - 1) // 8
        return [(b, 8 * b - lsb) for b in range(first, last + 1)]
    lsb_int = motorola_lsb(signal, length)
    msb_seq = 8 * length - lsb_int - signal.length
    first, last = msb_seq // 8, (msb_seq + signal.length - 1) // 8
    return [(b, 8 * (length - 1 - b) - lsb_int) for b in range(first, last + 1)]


def fits(signal: Any, length: int) -> bool:
    """Whether a signal lies inside a `length`-byte message (non-strict DBCs can break this)."""
    bits = 8 * length
    if signal.byte_order == "little_endian":
        return signal.start + signal.length <= bits
    return 0 <= motorola_lsb(signal, length) <= bits - signal.length


def field_bits(signal: Any) -> list[tuple[int, int]]:
    """(byte, bit within byte) of each bit of a signal's raw field, least significant first.

    Little-endian: raw bit i is bit start+i of the payload read as a little-endian integer. Big-endian
    (cantools' Motorola convention): raw bits run down the payload in network order from the MSB.
    """
    n = int(signal.length)
    if signal.byte_order == "little_endian":
        return [((signal.start + i) // 8, (signal.start + i) % 8) for i in range(n)]
    msb = network_start(signal)
    out = []
    for i in range(n):
        p = msb + n - 1 - i
        out.append((p // 8, 7 - p % 8))
    return out


def field_raw(payload: np.ndarray, bits: list[tuple[int, int]]) -> np.ndarray:
    """The unsigned raw value of a bit field for every row of an (n, bytes) uint8 payload matrix."""
    out = np.zeros(payload.shape[0], dtype=np.uint64)
    for i, (b, p) in enumerate(bits):
        out |= ((payload[:, b] >> np.uint8(p)) & np.uint8(1)).astype(np.uint64) << np.uint64(i)
    return out


def field_mask(bits: list[tuple[int, int]], width: int) -> np.ndarray:
    """A uint8 row of `width` bytes with the field's bits set (to zero a checksum before recomputing it)."""
    mask = np.zeros(width, dtype=np.uint8)
    for b, p in bits:
        mask[b] |= np.uint8(1 << p)
    return mask
