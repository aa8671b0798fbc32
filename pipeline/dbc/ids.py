"""CAN frame ids as DBC files write them: the extended flag (bit 31) and the J1939 parameter group number."""

from __future__ import annotations

EXT_FLAG = 0x80000000  # a DBC's BO_ id with this bit set is a 29-bit (extended) id
MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFFFFFF


def j1939_pgn(frame_id: int) -> int:
    """PGN of a 29-bit id as cantools.j1939.pgn_from_frame_id computes it (PDU1: PS cleared)."""
    pgn = (frame_id >> 8) & 0x3FFFF
    return pgn & 0x3FF00 if ((pgn >> 8) & 0xFF) < 240 else pgn
