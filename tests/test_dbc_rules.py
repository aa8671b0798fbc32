"""The CAN rules defined once in pipeline/dbc/rules.py: the encoder fills them and the quality report checks
them with the same definitions (bit layout, counter wrap), so an encoded stream is clean by construction.

Truth: cantools' own encode of each signal (for the bit layout), and the frames the test itself built.
"""

from __future__ import annotations

import cantools
import numpy as np
import pytest

from pipeline.dbc import load_dbcs
from pipeline.dbc.rules import (
    RoleError,
    byte_shifts,
    checksum_assumed,
    counter_modulus,
    field_bits,
    fits,
    message_roles,
)
from pipeline.quality import can_quality
from pipeline.sim.can_encode import EncodeError, encode_frames

T0 = 1_700_000_000_000_000_000

# SCALED: a 4-bit counter stored at half scale (raw 0..15 = 0.0..7.5); the encoder must wrap at raw 16,
# which is where the quality check expects the wrap.
DBC = """VERSION ""
BS_:
BU_: A
BO_ 256 SCALED: 8 A
 SG_ CNT : 0|4@1+ (0.5,0) [0|7.5] "" A
 SG_ CHK : 4|4@1+ (1,0) [0|15] "" A
 SG_ BE12 : 11|12@0+ (1,0) [0|4095] "" A
 SG_ LE13 : 29|13@1+ (1,0) [0|8191] "" A
 SG_ BE4 : 63|4@0+ (1,0) [0|15] "" A
BO_ 257 TWO_COUNTERS: 2 A
 SG_ C1 : 0|4@1+ (1,0) [0|15] "" A
 SG_ C2 : 8|4@1+ (1,0) [0|15] "" A
CM_ SG_ 256 CHK "nibble sum, an ASSUMPTION for this test";
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_ BO_ "N2cBus" STRING ;
BA_DEF_ BO_ "N2cChecksum" STRING ;
BA_DEF_ SG_ "N2cRole" STRING ;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_DEF_DEF_ "N2cBus" "";
BA_DEF_DEF_ "N2cChecksum" "";
BA_DEF_DEF_ "N2cRole" "data";
BA_ "GenMsgCycleTime" BO_ 256 10;
BA_ "N2cBus" BO_ 256 "can0";
BA_ "N2cChecksum" BO_ 256 "hyundai_nibble_sum";
BA_ "N2cRole" SG_ 256 CNT "counter";
BA_ "N2cRole" SG_ 256 CHK "checksum";
BA_ "N2cRole" SG_ 257 C1 "counter";
BA_ "N2cRole" SG_ 257 C2 "counter";
"""


@pytest.fixture()
def dbc(tmp_path):
    path = tmp_path / "rules.dbc"
    path.write_text(DBC)
    return path, cantools.database.load_file(path)


def test_bit_layout_helpers_agree_with_cantools(dbc):
    _, db = dbc
    msg = db.get_message_by_name("SCALED")
    for sig in msg.signals:
        assert fits(sig, msg.length)
        raw = (1 << sig.length) - 1  # every bit of the field set, through cantools
        data = msg.encode({s.name: (raw * s.scale + s.offset if s is sig else 0) for s in msg.signals},
                          scaling=True, strict=False)
        set_bits = {(b, p) for b in range(8) for p in range(8) if data[b] >> p & 1}
        assert set(field_bits(sig)) == set_bits, sig.name
        from_shifts = {(b, p) for b, shift in byte_shifts(sig, msg.length) for p in range(8)
                       if ((raw >> shift) if shift >= 0 else (raw << -shift)) >> p & 1}
        assert from_shifts == set_bits, sig.name


def test_scaled_counter_wraps_where_the_quality_check_expects(dbc):
    path, db = dbc
    msg = db.get_message_by_name("SCALED")
    roles = message_roles(msg)
    assert (roles.counter, roles.checksum, roles.checksum_algorithm) == ("CNT", "CHK", "hyundai_nibble_sum")
    assert counter_modulus(msg.get_signal_by_name("CNT")) == 16
    assert checksum_assumed(msg.get_signal_by_name("CHK"))
    n = 50
    frames = encode_frames(msg, {"BE12": np.arange(n) % 4096, "LE13": 7, "BE4": 3},
                           T0 + np.arange(n) * 10_000_000)
    counters = [msg.decode(d, decode_choices=False)["CNT"] for d in frames["data"].to_list()]
    assert counters == [(i % 16) * 0.5 for i in range(n)]  # raw 0..15, then 0 again
    rep = can_quality(frames, None, load_dbcs([str(path)]))
    (row,) = [r for r in rep["ids"] if r["message"] == "SCALED"]
    assert row["counter"]["modulus"] == 16 and row["counter"]["jumps"] == 0 and row["counter"]["repeats"] == 0
    assert row["checksum"]["failures"] == 0 and row["checksum"]["algorithm_assumed"]
    assert rep["totals"]["checksum_failures_unverified"] == 0 and rep["totals"]["frames_lost"] == 0


def test_unusable_roles_are_a_role_error_and_an_encode_error(dbc):
    _, db = dbc
    msg = db.get_message_by_name("TWO_COUNTERS")
    with pytest.raises(RoleError, match="two counter signals"):
        message_roles(msg)
    with pytest.raises(EncodeError, match="two counter signals"):
        encode_frames(msg, {}, np.array([T0]), bus="can0")
