"""The simulator's CAN encoder: columns of physical signal values -> frames table -> candump -L log.

`encode_frames(message, values, t_ns)` is the vectorised inverse of DBC decoding: it converts each
signal's physical values to raw integers exactly as cantools' `Message.encode(scaling=True)` does
(`round((value - offset) / scale)`, Python/numpy round-half-to-even; float signals as IEEE bits),
packs them into payload bytes for little- and big-endian signals, and fills the n2c signal roles that
the DBC declares (attributes, see docs/vehicle-map.md; the rules and the bit layout are defined once in
`pipeline.dbc.rules`, which the quality report checks against):

  N2cRole "counter"   rolling counter, +1 per frame, wraps at the raw value of max + 1 (or 2**length)
  N2cRole "checksum"  computed over the packed frame with the algorithm named by N2cChecksum
  N2cRole "magic"     constant (DBC min == max), e.g. OSCC's 0x05 0xCC; any signal with min == max counts

`write_candump_log(frames, path)` writes the frames table as a candump -L log with exact microsecond
timestamps, vectorised with polars string expressions, atomically.
"""

from __future__ import annotations

import difflib
import functools
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.core.atomic import write_atomic
from pipeline.core.startup import lazy_import
from pipeline.dbc.rules import (
    BUS_ATTRIBUTE,
    CHECKSUMS,
    MessageRoles,
    RoleError,
    byte_shifts,
    counter_modulus,
    fits,
    message_bus,
    message_roles,
    motorola_lsb,
    raw_limits,
)
from pipeline.frames.schema import FRAMES_COLUMNS, frames_schema

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work
pa = lazy_import("pyarrow")

_VALID_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))


class EncodeError(ValueError):
    """Values that cannot be encoded into a message: names the message, the signal and the first bad row."""


def _roles(message: Any) -> MessageRoles:
    """The message's n2c roles (pipeline.dbc.rules); a DBC whose roles are unusable is an EncodeError."""
    try:
        return message_roles(message)
    except RoleError as exc:
        raise EncodeError(str(exc)) from exc


# ----------------------------------------------------------------------------------------------------
# physical -> raw, and bit packing (the bit layout is pipeline.dbc.rules')
# ----------------------------------------------------------------------------------------------------


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _to_raw(message: Any, sig: Any, phys: np.ndarray) -> np.ndarray:
    """Physical values -> raw bit patterns (uint64, two's complement masked to the field), as cantools."""
    where = f"message {message.name}, signal {sig.name}"
    bad = ~np.isfinite(phys)
    if bad.any():
        i = _first_bad(bad)
        raise EncodeError(f"{where}: row {i} is {float(phys[i])}, expected a finite number")
    if sig.minimum is not None or sig.maximum is not None:  # cantools' strict range check on the scaled value
        lo = -np.inf if sig.minimum is None else sig.minimum
        hi = np.inf if sig.maximum is None else sig.maximum
        bad = ~((phys >= lo) & (phys <= hi))
        if bad.any():
            i = _first_bad(bad)
            raise EncodeError(f"{where}: row {i} value {float(phys[i])!r} outside the DBC range [{lo}, {hi}]")
    if sig.is_float:
        if sig.length == 32:
            return phys.astype("<f4").view("<u4").astype(np.uint64)
        if sig.length == 64:
            return phys.astype("<f8").view("<u8")
        raise EncodeError(f"{where}: float signals must be 32 or 64 bits, not {sig.length}")
    conv = sig.conversion
    raw_f = np.rint((phys - conv.offset) / conv.scale)  # rint: round half to even, like Python's round()
    rlo, rhi = raw_limits(sig)
    bad = (raw_f < rlo) | (raw_f > rhi)
    if bad.any():
        i = _first_bad(bad)
        raise EncodeError(
            f"{where}: row {i} value {float(phys[i])!r} needs raw {raw_f[i]:.0f}, "
            f"outside the {sig.length}-bit field [{rlo}, {rhi}]"
        )
    if sig.length == 64 and not sig.is_signed:
        return raw_f.astype(np.uint64)
    mask = np.uint64((1 << sig.length) - 1)
    return raw_f.astype(np.int64).astype(np.uint64) & mask


def _check_fits(message: Any, sig: Any) -> None:
    """A signal must lie inside the message (non-strict DBCs can break this; cantools strict refuses them)."""
    if not fits(sig, message.length):
        raise EncodeError(f"message {message.name}: signal {sig.name} does not fit in {message.length} bytes")


def _scatter(payload: np.ndarray, raw: np.ndarray, sig: Any) -> None:
    length = payload.shape[1]
    for b, shift in byte_shifts(sig, length):
        part = raw >> np.uint64(shift) if shift >= 0 else raw << np.uint64(-shift)
        payload[:, b] |= (part & np.uint64(0xFF)).astype(np.uint8)


def _column(values: Any, n: int, message: Any, name: str) -> np.ndarray:
    a = np.asarray(values)
    if a.dtype.kind not in "biuf":
        raise EncodeError(
            f"message {message.name}, signal {name}: expected numbers (physical values), got dtype {a.dtype}"
        )
    a = a.astype(np.float64, copy=False)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise EncodeError(f"message {message.name}, signal {name}: {a.shape[0]} values for {n} frames")
    return a


def encode_payloads(
    message: Any, values: Mapping[str, Any], n: int, *, counter_start: int = 0
) -> np.ndarray:
    """Encode `n` frames of one message into an (n, length) uint8 payload matrix.

    `values` maps every data signal to an array of n physical values (or a scalar, broadcast). Counter,
    checksum and constant signals are filled automatically unless given (a given counter is used as is;
    a checksum is always recomputed). Raises EncodeError for missing/unknown signals, non-finite or
    out-of-range values, naming the signal and the first bad row.
    """
    roles = _roles(message)
    names = {s.name for s in message.signals}
    unknown = [k for k in values if k not in names]
    if unknown:
        hints = [f"{k!r}" + "".join(f" (did you mean {c!r}?)" for c in difflib.get_close_matches(k, names, 1))
                 for k in unknown]
        raise EncodeError(f"message {message.name} has no signal(s) {', '.join(hints)}")
    auto = set(roles.constants) | {roles.counter, roles.checksum} - {None}
    missing = [s.name for s in message.signals if s.name not in values and s.name not in auto]
    if missing:
        raise EncodeError(f"message {message.name}: no values for signal(s) {', '.join(missing)}")

    length = message.length
    # <= 8 bytes: OR each signal into one uint64 word per frame (little-endian signals) or into the
    # big-endian integer of the frame (Motorola signals); longer (CAN FD) frames scatter byte by byte.
    words = 0 < length <= 8
    le_word = np.zeros(n, dtype=np.uint64)
    be_word = np.zeros(n, dtype=np.uint64)
    payload = np.zeros((n, length), dtype=np.uint8)
    for sig in message.signals:
        if sig.name == roles.checksum:
            continue
        if sig.name in values:
            phys = _column(values[sig.name], n, message, sig.name)
        elif sig.name == roles.counter:
            modulus = counter_modulus(sig)
            phys = ((counter_start + np.arange(n, dtype=np.int64)) % modulus) * sig.scale + sig.offset
        else:
            phys = np.full(n, roles.constants[sig.name])
        _check_fits(message, sig)
        raw = _to_raw(message, sig, phys)
        if not words:
            _scatter(payload, raw, sig)
        elif sig.byte_order == "little_endian":
            le_word |= raw << np.uint64(sig.start)
        else:
            be_word |= raw << np.uint64(motorola_lsb(sig, length))
    if words:
        payload |= le_word.astype("<u8").view(np.uint8).reshape(n, 8)[:, :length]
        aligned = be_word << np.uint64(64 - 8 * length)
        payload |= aligned.astype(">u8").view(np.uint8).reshape(n, 8)[:, :length]

    if roles.checksum is not None and roles.checksum_algorithm is not None:
        fn, _ = CHECKSUMS[roles.checksum_algorithm]
        _scatter(payload, fn(payload), message.get_signal_by_name(roles.checksum))
    return payload


def binary_series(payload: np.ndarray) -> pl.Series:
    """An (n, width) uint8 matrix as a polars Binary column, without a Python loop."""
    n, length = payload.shape
    fixed = pa.FixedSizeBinaryArray.from_buffers(
        pa.binary(length), n, [None, pa.py_buffer(np.ascontiguousarray(payload).tobytes())]
    )
    return pl.Series("data", fixed.cast(pa.binary()), dtype=pl.Binary)


def encode_frames(
    message: Any,
    values: Mapping[str, Any],
    t_ns: Any,
    *,
    bus: str | None = None,
    counter_start: int = 0,
) -> pl.DataFrame:
    """Encode columns of physical values (one row per frame) into a frames table (pipeline.frames.schema).

    `t_ns` (int64 UTC epoch ns, non-decreasing) gives the frame times; `bus` defaults to the message's
    N2cBus DBC attribute. Bytes equal cantools' `encode_message(name, values, scaling=True)` frame by frame.
    """
    t = np.asarray(t_ns)
    if t.ndim != 1 or t.dtype.kind not in "iu":
        raise EncodeError(f"message {message.name}: t_ns must be a 1-D integer array of UTC epoch "
                          "nanoseconds")
    t = t.astype(np.int64, copy=False)
    if t.size > 1 and (np.diff(t) < 0).any():
        i = _first_bad(np.diff(t) < 0) + 1
        raise EncodeError(f"message {message.name}: t_ns decreases at row {i} ({t[i - 1]} -> {t[i]})")
    bus = bus if bus is not None else message_bus(message)
    if bus is None:
        raise EncodeError(f"message {message.name}: no bus given and the DBC has no {BUS_ATTRIBUTE} "
                          "attribute")
    payload = encode_payloads(message, values, t.size, counter_start=counter_start)
    n = t.size
    return pl.DataFrame(
        {
            "t_ns": pl.Series("t_ns", t, dtype=pl.Int64),
            "bus": pl.repeat(bus, n, dtype=pl.String, eager=True),
            "id": pl.Series("id", np.full(n, message.frame_id, dtype=np.uint32), dtype=pl.UInt32),
            "extended": pl.Series("extended", np.full(n, bool(message.is_extended_frame)), dtype=pl.Boolean),
            "fd": pl.Series("fd", np.full(n, bool(message.is_fd)), dtype=pl.Boolean),
            "dlc": pl.Series("dlc", np.full(n, message.length, dtype=np.uint8), dtype=pl.UInt8),
            "data": binary_series(payload),
        },
        schema=frames_schema(),
    )


def encode_messages(
    db: Any, streams: Mapping[str, tuple[Mapping[str, Any], Any]], *, bus: str | None = None
) -> pl.DataFrame:
    """Encode several messages ({name: (values, t_ns)}) into one frames table, stably sorted by t_ns."""
    return concat_frames(
        encode_frames(db.get_message_by_name(name), vals, t, bus=bus) for name, (vals, t) in streams.items()
    )


def clip_to_signal_ranges(
    message: Any, values: Mapping[str, Any]
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Saturate physical values to what each signal can carry (DBC [min, max] and its bit field).

    Returns the clipped columns and, per signal, how many values were clipped (signals with none omitted),
    so a caller that wants sensor-like saturation can count it instead of failing in `encode_frames`.
    """
    out: dict[str, np.ndarray] = {}
    counts: dict[str, int] = {}
    for name, v in values.items():
        sig = message.get_signal_by_name(name)
        a = np.asarray(v, dtype=np.float64)
        lo = -np.inf if sig.minimum is None else sig.minimum
        hi = np.inf if sig.maximum is None else sig.maximum
        if not sig.is_float:
            rlo, rhi = raw_limits(sig)
            plo, phi = sorted((rlo * sig.scale + sig.offset, rhi * sig.scale + sig.offset))
            lo, hi = max(lo, plo), min(hi, phi)
        clipped = np.clip(a, lo, hi)
        n_clipped = int(np.count_nonzero(clipped != a) - np.count_nonzero(np.isnan(a)))
        if n_clipped:
            counts[name] = n_clipped
        out[name] = clipped
    return out, counts


# ----------------------------------------------------------------------------------------------------
# candump -L writer
# ----------------------------------------------------------------------------------------------------


_HEX2 = np.frombuffer(b"".join(f"{i:02X}".encode() for i in range(256)), dtype=np.uint8).reshape(256, 2)
_HEX2_U16 = _HEX2.view(np.uint16).reshape(256)  # the same two characters as one 16-bit gather
_DEC3 = np.frombuffer(b"".join(f"{i:03d}".encode() for i in range(1000)), dtype=np.uint8).reshape(1000, 3)


@functools.cache
def _std_ids() -> pl.Series:
    """The 0x800 standard ids as 3-digit uppercase hex (a String column; made on first use)."""
    return pl.Series([f"{i:03X}" for i in range(0x800)], dtype=pl.String)


def _strings(chars: np.ndarray, lens: np.ndarray | None = None) -> pl.Series:
    """Rows of an (n, width) ASCII matrix as a polars String column (the first lens[i] chars of row i)."""
    n, width = chars.shape
    if lens is None:
        flat = np.ascontiguousarray(chars).reshape(-1)
        offsets = np.arange(n + 1, dtype=np.int64) * width
    else:
        flat = chars[np.arange(width)[None, :] < lens[:, None]]
        offsets = np.concatenate(([0], np.cumsum(lens, dtype=np.int64)))
    arr = pa.LargeStringArray.from_buffers(n, pa.py_buffer(offsets), pa.py_buffer(flat.tobytes()))
    return pl.Series(arr, dtype=pl.String)


def _hex_ids(ids: np.ndarray, extended: np.ndarray) -> pl.Series:
    """Uppercase hex identifiers: 8 digits for extended ids, 3 for standard (how readers tell them apart)."""
    if not extended.any():
        return _std_ids().gather(ids)
    full = _HEX2[ids.astype(">u4").view(np.uint8).reshape(-1, 4)].reshape(-1, 8)
    keep = np.where(extended, 8, 3)
    start = 8 - keep
    shifted = np.take_along_axis(full, (start[:, None] + np.arange(8)[None, :]) % 8, axis=1)
    return _strings(shifted, keep)


def _hex_data(data: pl.Series) -> pl.Series:
    """Uppercase hex of every payload (2 characters per byte), via a byte -> hex lookup table."""
    arr = data.to_arrow()
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    arr = arr.cast(pa.large_binary())
    n = len(arr)
    offsets = np.frombuffer(arr.buffers()[1], dtype=np.int64, count=n + 1, offset=arr.offset * 8)
    raw = arr.buffers()[2]
    values = np.frombuffer(raw, dtype=np.uint8) if raw is not None else np.zeros(0, dtype=np.uint8)
    values = values[offsets[0] : offsets[-1]]
    hexed = _HEX2_U16[values]
    out = pa.LargeStringArray.from_buffers(n, pa.py_buffer(2 * (offsets - offsets[0])),
                                           pa.py_buffer(hexed.tobytes()))
    return pl.Series(out, dtype=pl.String)


def candump_lines(frames: pl.DataFrame, *, first_row: int = 0) -> pl.Series:
    """The candump -L line of every frame: `(sec.usec) bus ID#DATA`, FD `ID##<flags>DATA`, uppercase hex.

    Standard ids get 3 hex digits, extended ids 8. Timestamps are floor(t_ns / 1000) microseconds by
    integer arithmetic, so they are exact. Optional boolean columns `brs`/`esi` set the FD flags nibble
    (default 0). Rows keep table order. Raises ValueError naming the first frame that cannot be written
    (counted from `first_row`).
    """
    missing = [c for c in FRAMES_COLUMNS if c not in frames.columns]
    if missing:
        raise ValueError(f"frames table lacks columns {missing}")
    n = frames.height
    t = frames["t_ns"].cast(pl.Int64).to_numpy()
    if n and (t < 0).any():
        i = _first_bad(t < 0)
        raise ValueError(f"frame {first_row + i}: t_ns {t[i]} is before 1970; "
                         "candump -L timestamps are non-negative")
    usec = (t % 1_000_000_000) // 1000
    ids = frames["id"].cast(pl.UInt32).to_numpy()
    ext = frames["extended"].to_numpy().astype(bool)
    fd = frames["fd"].to_numpy().astype(bool)
    lens = frames["data"].bin.size().fill_null(0).to_numpy()
    if n:
        bad = np.where(ext, ids > 0x1FFFFFFF, ids > 0x7FF)
        if bad.any():
            i = _first_bad(bad)
            raise ValueError(f"frame {first_row + i}: id 0x{ids[i]:X} does not fit a "
                             f"{'29' if ext[i] else '11'}-bit identifier")
        bad = (np.where(fd, ~np.isin(lens, sorted(_VALID_FD_LENGTHS)), lens > 8)
               | frames["data"].is_null().to_numpy())
        if bad.any():
            i = _first_bad(bad)
            raise ValueError(f"frame {first_row + i}: {lens[i]} data bytes is not a valid "
                             f"{'CAN FD' if fd[i] else 'CAN'} payload")
        bus = frames["bus"].unique()
        if bus.is_null().any() or bus.str.contains(r"\s").any() or (bus.str.len_bytes() == 0).any():
            raise ValueError("bus names must be non-empty and contain no whitespace in a candump log")
    flags = pl.lit(0, dtype=pl.Int64)
    if "brs" in frames.columns:
        flags = flags + pl.col("brs").fill_null(False).cast(pl.Int64)
    if "esi" in frames.columns:
        flags = flags + 2 * pl.col("esi").fill_null(False).cast(pl.Int64)
    if fd.any():
        sep = pl.when(pl.col("fd")).then(pl.lit("##") + flags.cast(pl.String)).otherwise(pl.lit("#"))
    else:
        sep = pl.lit("#")
    return frames.select(
        pl.concat_str(
            [
                pl.lit("("),
                (pl.col("t_ns") // 1_000_000_000).cast(pl.String),
                pl.lit("."),
                pl.lit(_strings(np.hstack([_DEC3[usec // 1000], _DEC3[usec % 1000]]))),
                pl.lit(") "),
                pl.col("bus"),
                pl.lit(" "),
                pl.lit(_hex_ids(ids, ext)),
                sep,
                pl.lit(_hex_data(frames["data"])),
            ]
        ).alias("line")
    ).to_series()


def format_candump(frames: pl.DataFrame, *, first_row: int = 0) -> bytes:
    """A frames table as candump -L text (one line per frame, each ending in a newline)."""
    if frames.height == 0:
        return b""
    return (candump_lines(frames, first_row=first_row).str.join("\n").item() + "\n").encode("ascii")


_WRITE_CHUNK_ROWS = 1 << 20  # bounds the formatted text held in memory (~50 MB per chunk)


def write_candump_log(frames: pl.DataFrame, path: str | Path) -> int:
    """Write a frames table as a candump -L log in stable time order, atomically; returns the line count.

    The text goes to a temporary file in the target's directory, which then replaces the target, so a
    reader never sees a half-written log.
    """
    if frames.height > 1 and not frames["t_ns"].is_sorted():
        frames = frames.sort("t_ns", maintain_order=True)
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            for start in range(0, frames.height, _WRITE_CHUNK_ROWS):
                fh.write(format_candump(frames.slice(start, _WRITE_CHUNK_ROWS), first_row=start))

    write_atomic(path, write)
    return frames.height


def concat_frames(tables: Iterable[pl.DataFrame]) -> pl.DataFrame:
    """Concatenate frames tables and sort them stably by t_ns (ties keep input order)."""
    tables = list(tables)
    if not tables:
        return pl.DataFrame(schema=frames_schema())
    return pl.concat(tables).sort("t_ns", maintain_order=True)
