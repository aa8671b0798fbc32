"""Loading DBCs: strict with lenient fallback, clear errors, CLI specs, and decoding imperfect DBCs."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from cantools.database.errors import DecodeError

from pipeline.dbc import ALL_BUSES, DbcError, decode_frames, describe_dbc, load_dbc, load_dbcs, parse_dbc_spec

HEADER = 'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\n'

GOOD = HEADER + """BO_ 291 Speed: 8 ECU
 SG_ VehSpeed : 0|16@1+ (0.01,0) [0|655.35] "km/h" Vector__XXX
 SG_ Gear : 16|4@1+ (1,0) [0|15] "" Vector__XXX

VAL_ 291 Gear 0 "P" 1 "R" 2 "N" 3 "D" ;
"""

# Two signals share bits 8..15: cantools' strict check rejects this file.
OVERLAP = HEADER + """BO_ 256 Overlap: 8 ECU
 SG_ Wide : 0|16@1+ (1,0) [0|65535] "" Vector__XXX
 SG_ Inner : 8|8@1+ (0.5,0) [0|127.5] "bar" Vector__XXX
 SG_ Motorola : 39|8@0- (1,0) [-128|127] "" Vector__XXX
"""

# DLC says 4 bytes but a signal sits in byte 6 (a common real-world defect).
PAST_DLC = HEADER + """BO_ 512 Short: 4 ECU
 SG_ Lo : 0|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ Far : 48|8@1+ (1,0) [0|255] "" Vector__XXX
"""


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _frames(fid: int, payloads: list[bytes], bus: str = "can0", extended: bool = False) -> pl.DataFrame:
    n = len(payloads)
    return pl.DataFrame(
        {
            "t_ns": np.arange(n, dtype=np.int64),
            "bus": [bus] * n,
            "id": np.full(n, fid, dtype=np.uint32),
            "extended": [extended] * n,
            "fd": [False] * n,
            "dlc": np.array([len(p) for p in payloads], dtype=np.uint8),
            "data": payloads,
        },
        schema_overrides={"data": pl.Binary},
    )


def test_strict_dbc_loads_with_sha_and_no_warnings(tmp_path: Path) -> None:
    p = _write(tmp_path, "good.dbc", GOOD)
    d = load_dbc(p)
    assert d.strict and d.warnings == ()
    assert d.sha256 == hashlib.sha256(p.read_bytes()).hexdigest()
    assert [m.name for m in d.db.messages] == ["Speed"]
    assert d.path == str(p) and d.name == "good"


def test_overlapping_signals_fall_back_to_lenient_and_still_decode(tmp_path: Path) -> None:
    p = _write(tmp_path, "overlap.dbc", OVERLAP)
    d = load_dbc(p)
    assert not d.strict
    assert len(d.warnings) >= 1 and "overlap.dbc" in d.warnings[0] and "overlapping" in d.warnings[0]
    rng = np.random.default_rng(5)
    payloads = [bytes(rng.integers(0, 256, 8, dtype=np.uint8)) for _ in range(50)]
    # The premise: cantools itself cannot decode this message from a lenient load.
    with pytest.raises(DecodeError):
        d.db.decode_message(256, payloads[0], decode_choices=False)
    res = decode_frames(_frames(256, payloads), d)
    c = res.counts["Overlap"]
    assert c.decoded == 50 and c.cantools_undecodable == 50
    assert any("declared bit positions" in w for w in res.warnings)
    t = res.tables["Overlap"]
    # Independent truth: each signal at its declared position, by Python int arithmetic.
    le = [int.from_bytes(p, "little") for p in payloads]
    assert t["Wide"].to_list() == [x & 0xFFFF for x in le]
    assert t["Inner"].to_list() == [((x >> 8) & 0xFF) * 0.5 for x in le]
    be = [int.from_bytes(p, "big") for p in payloads]  # Motorola MSB at bit 39 = network bit 32
    raw = [(x >> (64 - 32 - 8)) & 0xFF for x in be]
    assert t["Motorola"].to_list() == [r - 256 if r >= 128 else r for r in raw]


def test_signal_past_dlc_decodes_from_longer_frames(tmp_path: Path) -> None:
    d = load_dbc(_write(tmp_path, "past.dbc", PAST_DLC))
    assert not d.strict and "does not fit" in d.warnings[0]
    payloads = ([bytes([i, 1, 2, 3, 4, 5, 100 + i, 7]) for i in range(10)] + [bytes([9, 9, 9, 9])]
                + [b"\x01\x02"])
    res = decode_frames(_frames(512, payloads), d)
    c = res.counts["Short"]
    assert (c.frames, c.decoded, c.short, c.long, c.cantools_undecodable) == (12, 11, 1, 10, 11)
    t = res.tables["Short"]
    assert t["Lo"].to_list() == [*range(10), 9]
    assert t["Far"].to_list() == [100 + i for i in range(10)] + [None]  # the 4-byte frame has no byte 6


def test_unreadable_files_raise_dbc_error_naming_the_file(tmp_path: Path) -> None:
    with pytest.raises(DbcError, match="nope.dbc.*not found"):
        load_dbc(tmp_path / "nope.dbc")
    bad = _write(tmp_path, "garbage.dbc", "BO_ this is not a dbc at all {{{\n")
    with pytest.raises(DbcError, match="garbage.dbc"):
        load_dbc(bad)
    with pytest.raises(DbcError, match="cannot be read"):
        load_dbc(tmp_path)  # a directory


def test_cli_specs_map_buses_to_dbcs(tmp_path: Path) -> None:
    a = _write(tmp_path, "a.dbc", GOOD)
    b = _write(tmp_path, "b.dbc", OVERLAP)
    assert parse_dbc_spec("dbc/x.dbc") == (ALL_BUSES, "dbc/x.dbc")
    assert parse_dbc_spec("can0=dbc/x.dbc") == ("can0", "dbc/x.dbc")
    assert parse_dbc_spec("dir/with=sign.dbc") == (ALL_BUSES, "dir/with=sign.dbc")
    dbcs = load_dbcs([str(a), f"can1={b}", f"can2={a}"])
    assert set(dbcs.by_bus) == {ALL_BUSES, "can1", "can2"}
    assert dbcs.by_bus[ALL_BUSES][0] is dbcs.by_bus["can2"][0]  # one file, loaded once
    assert [d.name for d in dbcs.for_bus("can1")] == ["b", "a"]  # own DBC first, then the catch-all
    assert [d.name for d in dbcs.for_bus("can7")] == ["a"]
    assert len(dbcs.warnings) == 1 and "b.dbc" in dbcs.warnings[0]
    assert dbcs.names_for(pl.DataFrame({"bus": ["can1", "can1", "can9"], "id": [256, 291, 5]})) == {
        ("can1", 256): "Overlap", ("can1", 291): "Speed"}
    assert set(dbcs.sha256.values()) == {hashlib.sha256(a.read_bytes()).hexdigest(),
                                           hashlib.sha256(b.read_bytes()).hexdigest()}
    with pytest.raises(DbcError, match="missing.dbc"):
        load_dbcs([f"can0={tmp_path / 'missing.dbc'}"])
    with pytest.raises(DbcError, match="no DBC"):
        load_dbcs([])


@pytest.mark.parametrize("encoding", ["utf-8", "cp1252"])
def test_units_survive_either_file_encoding(tmp_path: Path, encoding: str) -> None:
    text = HEADER + 'BO_ 1 Temp: 1 ECU\n SG_ Coolant : 0|8@1+ (1,-40) [-40|215] "°C" Vector__XXX\n'
    p = tmp_path / "enc.dbc"
    p.write_bytes(text.encode(encoding))
    d = load_dbc(p)
    assert d.db.messages[0].signals[0].unit == "°C"
    desc = describe_dbc(d)
    assert desc["sha256"] == d.sha256 and desc["messages"][0]["signals"][0]["unit"] == "°C"


def test_names_for_resolves_like_the_decoder(tmp_path: Path) -> None:
    text = HEADER + 'BO_ 2565866496 EEC1: 8 ECU\n SG_ Rpm : 24|16@1+ (0.125,0) [0|8031] "rpm" Vector__XXX\n'
    dbcs = load_dbcs([str(_write(tmp_path, "j.dbc", text))])  # 2565866496 = 0x80000000 | 0x18F00400
    keys = [("can0", 0x18F00400), ("can0", 0x0CF00417), ("can0", 0x123)]
    assert dbcs.names_for(keys) == {("can0", 0x18F00400): "EEC1"}
    assert dbcs.names_for(keys, j1939=True) == {("can0", 0x18F00400): "EEC1", ("can0", 0x0CF00417): "EEC1"}
