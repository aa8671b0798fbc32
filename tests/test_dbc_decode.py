"""Decoding frames tables with pipeline.dbc: exact hard conversions, counters, buses, J1939, output files."""

from __future__ import annotations

import glob
import json
from pathlib import Path

import cantools
import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
from cantools.database.can import Database, Message, Signal
from cantools.database.conversion import BaseConversion

from pipeline.dbc import (
    LoadedDbc,
    compile_message,
    decode_frames,
    load_dbc,
    summary_dict,
    write_messages,
)
from tests.test_dbc_differential import compare

REPO = Path(__file__).resolve().parents[1]


def _frames(rows: list[tuple[int, str, int, bool, bytes]]) -> pl.DataFrame:
    """rows: (t_ns, bus, id, extended, data)."""
    return pl.DataFrame(
        {
            "t_ns": np.array([r[0] for r in rows], dtype=np.int64),
            "bus": [r[1] for r in rows],
            "id": np.array([r[2] for r in rows], dtype=np.uint32),
            "extended": [r[3] for r in rows],
            "fd": [len(r[4]) > 8 for r in rows],
            "dlc": np.array([len(r[4]) for r in rows], dtype=np.uint8),
            "data": [r[4] for r in rows],
        },
        schema_overrides={"data": pl.Binary},
    )


def _reload(messages: list[Message]) -> Database:
    return cantools.database.load_string(Database(messages).as_dbc_string(), database_format="dbc")


def _payloads(length: int, rng: np.random.Generator, n: int) -> list[bytes]:
    fixed = [bytes(length), b"\xff" * length, b"\x80" + bytes(length - 1), b"\x7f" + b"\xff" * (length - 1)]
    fixed += [bytes(length - 1) + b"\x80", b"\xff" * (length - 1) + b"\x7f"]
    return fixed + [bytes(rng.integers(0, 256, length, dtype=np.uint8)) for _ in range(n)]


CONVERSIONS = [(1, 0), (3, 5), (-2, 0), (1, 2**70), (3, 0.5), (2.0, 0.5), (0.1, 0), (1e-3, -5), (-0.25, 1e15)]


@pytest.mark.parametrize("byte_order", ["little_endian", "big_endian"])
def test_wide_signals_and_conversions_match_cantools(byte_order: str) -> None:
    """53..64-bit fields at unaligned positions (up to 9 bytes), every conversion class, ints past 64 bits."""
    msgs = []
    fid = 0x100
    for signed in (False, True):
        for scale, offset in CONVERSIONS:
            for length, pos in ((64, 0), (64, 5), (63, 3), (53, 7), (57, 60)):
                start = 8 * (pos // 8) + 7 - pos % 8 if byte_order == "big_endian" else pos
                conv = BaseConversion.factory(scale=scale, offset=offset)
                sig = Signal("X", start, length, byte_order=byte_order, is_signed=signed, conversion=conv)
                msgs.append(Message(fid, f"M{fid:X}", 16, [sig], is_fd=True))
                fid += 1
    db = _reload(msgs)
    rng = np.random.default_rng(11)
    kinds = set()
    compared = 0
    for msg in db.messages:
        plan = compile_message(msg)
        kinds.add((plan.signals[0].conversion, plan.signals[0].dtype, plan.signals[0].exact_numpy,
                   plan.signals[0].spans9))
        compared += compare(db, msg, _payloads(16, rng, 40))
    assert compared == len(db.messages) * 46
    # every path of the decoder ran: exact numpy, python-int fallback, >64-bit ints, 9-byte spans
    assert {k[1] for k in kinds} == {"Int64", "UInt64", "Float64", "Decimal"}
    assert any(not k[2] for k in kinds) and any(k[3] for k in kinds)


def test_float_signals_single_double_match_cantools() -> None:
    sigs = [
        Signal("F32le", 3, 32, conversion=BaseConversion.factory(is_float=True)),
        Signal("F64be", 47, 64, byte_order="big_endian",
               conversion=BaseConversion.factory(0.5, -1, is_float=True)),
    ]
    msg = Message(0x55, "Floats", 16, sigs, is_fd=True)
    db = _reload([msg])
    (m,) = db.messages
    assert [s.is_float for s in m.signals] == [True, True]
    rng = np.random.default_rng(3)
    specials = [np.float32(x).tobytes() for x in (np.nan, np.inf, -np.inf, -0.0, 1e-45)]
    payloads = _payloads(16, rng, 200)
    payloads += [(int.from_bytes(s, "little") << 3).to_bytes(16, "little") for s in specials]
    assert compare(db, m, payloads) == 2 * len(payloads)


def _mux_db() -> Database:
    text = """VERSION ""
BU_: ECU
BO_ 100 Mux: 8 ECU
 SG_ Sel M : 0|4@1+ (1,0) [0|15] "" Vector__XXX
 SG_ Common : 56|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ A m1 : 8|16@1- (0.1,0) [0|0] "V" Vector__XXX
 SG_ B m2 : 8|8@1+ (1,0) [0|0] "" Vector__XXX
 SG_ Sub m3M : 8|4@1+ (1,0) [0|0] "" Vector__XXX
 SG_ C m0 : 16|16@0+ (1,-100) [0|0] "" Vector__XXX
 SG_ D m2 : 40|8@1+ (2,0) [0|0] "" Vector__XXX
VAL_ 100 Sel 1 "ONE" 2 "TWO" 3 "SUB" 9 "EMPTY" ;
SG_MUL_VAL_ 100 A Sel 1-1;
SG_MUL_VAL_ 100 B Sel 2-2;
SG_MUL_VAL_ 100 Sub Sel 3-3;
SG_MUL_VAL_ 100 C Sub 0-1, 5-5;
SG_MUL_VAL_ 100 D Sub 2-2;
"""
    return cantools.database.load_string(text, database_format="dbc")


def test_nested_extended_multiplexing_and_counters() -> None:
    db = _mux_db()
    msg = db.get_message_by_name("Mux")
    rows = []
    payloads = []
    for i, (sel, sub) in enumerate([(1, 0), (2, 0), (3, 0), (3, 1), (3, 5), (3, 2), (9, 0), (4, 0), (3, 7),
                                    (0, 0)]):
        p = bytes([sel, sub | 0x30, 0x12, 0x34, 0, 0x44, 0, 0xAB])
        payloads.append(p)
        rows.append((1000 - i, "can0", 100, False, p))
    rows.append((5, "can0", 100, False, b"\x01\x02"))  # short: dropped, counted
    rows.append((6, "can0", 100, False, bytes([1, 0, 0, 0, 0, 0, 0, 7, 99])))  # long: decoded like cantools
    rows.append((7, "can0", 0x7FF, False, b"\x00"))  # unknown
    rows.append((8, "can1", 100, False, bytes(8)))  # this DBC applies to every bus
    res = decode_frames(_frames(rows), db)
    c = res.counts["Mux"]
    # Sel=4, Sel=0 (twice) and Sub=7 select no branch: cantools raises, we keep the row with branch
    # signals null.
    assert ((c.frames, c.decoded, c.short, c.long, c.mux_unknown, c.cantools_undecodable)
            == (13, 12, 1, 1, 4, 0))
    t = res.tables["Mux"]
    assert t["t_ns"].is_sorted() and t.columns == ["t_ns", "bus", *(s.name for s in msg.signals)]
    by_t = {r["t_ns"]: r for r in t.to_dicts()}
    assert by_t[1000]["A"] == 0x1230 * 0.1 and by_t[1000]["B"] is None
    assert by_t[999]["B"] == 0x30 and by_t[999]["A"] is None and by_t[999]["C"] is None
    # Motorola 16|16: network bits 23..38
    c_raw = (int.from_bytes(payloads[2], "big") >> (64 - 23 - 16)) & 0xFFFF
    assert by_t[998]["Sub"] == 0 and by_t[998]["C"] == c_raw - 100 and by_t[998]["D"] is None
    assert by_t[995]["D"] == 0x44 * 2 and by_t[995]["C"] is None
    assert by_t[994]["Sel"] == 9 and all(by_t[994][k] is None for k in "ABCD")  # valid choice, no children
    assert by_t[993]["Common"] == 0xAB and by_t[993]["A"] is None  # Sel=4: unknown
    assert by_t[6]["Common"] == 7  # the 9-byte frame decodes from its first 8 bytes
    assert set(t["bus"].to_list()) == {"can0", "can1"}
    assert res.unknown.to_dicts() == [{"bus": "can0", "id": 0x7FF, "extended": False, "frames": 1}]
    assert compare(db, msg, payloads) > 0  # and cantools agrees on every frame it decodes
    s = summary_dict(res)
    assert ((s["frames"], s["decoded"], s["messages"], s["unknown_ids"], s["unknown_frames"])
            == (14, 12, 1, 1, 1))
    assert (s["short_frames"], s["dlc_mismatch_frames"], s["mux_unknown_frames"]) == (1, 1, 4)
    assert s["by_message"]["Mux"]["mux_unknown"] == 4 and s["unknown"][0]["id"] == "0x7FF"
    json.dumps(s)


def test_allow_truncated_matches_cantools() -> None:
    db = _mux_db()
    msg = db.get_message_by_name("Mux")
    payloads = [bytes([1, 2, 3]), bytes([3, 2, 3, 4]), bytes([3, 0x11]), b"", bytes([2, 5, 6, 7, 8, 9, 10])]
    assert compare(db, msg, payloads, allow_truncated=True) > 0


def test_buses_use_their_own_dbc_and_names_stay_distinct() -> None:
    s_a = [Signal("Speed", 0, 16, conversion=BaseConversion.factory(0.01, 0), unit="km/h")]
    s_b = [Signal("Torque", 8, 12, is_signed=True, unit="Nm")]
    db_a = _reload([Message(0x10, "Status", 8, s_a)])
    db_b = _reload([Message(0x10, "Status", 4, s_b), Message(0x18FEF100, "EEC1", 8, [Signal("Rpm", 24, 16)],
                                                             is_extended_frame=True)])
    a = LoadedDbc.of(db_a, "a.dbc", "a" * 64)
    b = LoadedDbc.of(db_b, "b.dbc", "b" * 64)
    rows = [(1, "can0", 0x10, False, bytes([0x10, 0x27, 0, 0, 0, 0, 0, 0])),
            (2, "can1", 0x10, False, bytes([0, 0xFF, 0x0F, 0])),
            (3, "can1", 0x18FEF100, True, bytes(8)),
            (4, "can0", 0x18FEF100, True, bytes(8))]
    res = decode_frames(_frames(rows), {"can0": a, "can1": b})
    assert set(res.tables) == {"Status", "Status__b", "EEC1"}
    assert res.tables["Status"]["Speed"].to_list() == [100.0]
    assert res.tables["Status__b"]["Torque"].to_list() == [-1]
    assert res.unknown.to_dicts() == [{"bus": "can0", "id": 0x18FEF100, "extended": True, "frames": 1}]
    assert any("Status__b" in w for w in res.warnings)


def test_j1939_matches_by_pgn() -> None:
    msgs = [
        Message(0x18FEF100, "CCVS", 8,
                [Signal("WheelSpeed", 8, 16, conversion=BaseConversion.factory(1 / 256, 0))],
                is_extended_frame=True),
        Message(0x18EA00FE, "RQST", 3, [Signal("Pgn", 0, 24)], is_extended_frame=True),  # PDU1: PS = dest
    ]
    db = _reload(msgs)
    data = bytes([0, 0x00, 0x19, 0, 0, 0, 0, 0])
    rows = [(1, "j", 0x0CFEF117, True, data),  # other priority and source address
            (2, "j", 0x18FEF100, True, data),
            (3, "j", 0x18EA17F9, True, bytes([0xEC, 0xFE, 0])),  # other destination and source
            (4, "j", 0x18FEF200, True, data)]  # other PGN
    plain = decode_frames(_frames(rows), db)
    assert plain.counts["CCVS"].decoded == 1 and plain.unknown_frames == 3
    res = decode_frames(_frames(rows), db, j1939=True)
    t = res.tables["CCVS"]
    assert t["j1939_sa"].to_list() == [0x17, 0x00]
    expected = db.decode_message(0x18FEF100, data, decode_choices=False)["WheelSpeed"]
    assert t["WheelSpeed"].to_list() == [expected, expected] == [0x1900 / 256] * 2
    assert (res.tables["RQST"]["Pgn"].to_list() == [0xFEEC]
            and res.tables["RQST"]["j1939_sa"].to_list() == [0xF9])
    assert res.unknown.to_dicts() == [{"bus": "j", "id": 0x18FEF200, "extended": True, "frames": 1}]


def test_empty_and_degenerate_tables_do_not_crash() -> None:
    db = _mux_db()
    empty = _frames([]).head(0)
    res = decode_frames(empty, db)
    assert res.tables == {} and res.unknown.height == 0
    nulls = _frames([(1, "c", 100, False, bytes(8)), (2, "c", 100, False, bytes(8))])
    nulls = nulls.with_columns(
        pl.when(pl.col("t_ns") == 1).then(None).otherwise(pl.col("data")).alias("data"))
    res = decode_frames(nulls, db)
    assert res.counts["Mux"].short == 1 and res.counts["Mux"].decoded == 1


def test_output_types_follow_cantools_types() -> None:
    sigs = [
        Signal("U64", 0, 64),
        Signal("S12", 64, 12, is_signed=True),
        Signal("Lin", 76, 8, conversion=BaseConversion.factory(2, -10)),
        Signal("Phys", 84, 12, conversion=BaseConversion.factory(0.1, 0)),
        Signal("Named", 96, 4, conversion=BaseConversion.factory(1, 0, choices={0: "Off", 1: "On"})),
    ]
    db = _reload([Message(0x321, "Types", 16, sigs, is_fd=True)])
    res = decode_frames(_frames([(0, "can0", 0x321, False, b"\xff" * 16)]), db)
    t = res.tables["Types"]
    assert t.schema["U64"] == pl.UInt64 and t["U64"][0] == 2**64 - 1
    assert t.schema["S12"] == pl.Int64 and t["S12"][0] == -1
    assert t.schema["Lin"] == pl.Int64 and t["Lin"][0] == 255 * 2 - 10
    assert t.schema["Phys"] == pl.Float64 and t.schema["Named"] == pl.Int64 and t["Named"][0] == 15


def test_write_messages_atomic_with_metadata_and_deterministic(tmp_path: Path) -> None:
    db = _mux_db()
    loaded = LoadedDbc.of(db, "mux.dbc", "c" * 64)
    rng = np.random.default_rng(2)
    rows = [(i, "can0", 100, False, bytes([1 + i % 3]) + bytes(rng.integers(0, 256, 7, dtype=np.uint8)))
            for i in range(300)]
    res = decode_frames(_frames(rows), loaded)
    paths = write_messages(res, tmp_path / "out", dbc_sha256={"*=mux.dbc": "c" * 64}, source="drive1/can.log")
    assert list(paths) == ["Mux"] and paths["Mux"] == tmp_path / "out" / "Mux.parquet"
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["Mux.parquet"]  # no temp files left
    back = pl.read_parquet(paths["Mux"])
    assert back.equals(res.tables["Mux"])
    schema = pq.read_schema(paths["Mux"])
    meta = {k.decode(): v.decode() for k, v in schema.metadata.items() if k.startswith(b"n2c.")}
    assert meta["n2c.dbc_sha256"] == "c" * 64 and meta["n2c.frame_id"] == "100"
    assert json.loads(meta["n2c.choices"]) == {"Sel": {"1": "ONE", "2": "TWO", "3": "SUB", "9": "EMPTY"}}
    assert json.loads(meta["n2c.dbcs"]) == {"*=mux.dbc": "c" * 64} and meta["n2c.source"] == "drive1/can.log"
    assert schema.field("A").metadata[b"unit"] == b"V" and schema.field("t_ns").metadata[b"unit"] == b"ns"
    first = paths["Mux"].read_bytes()
    write_messages(res, tmp_path / "out", dbc_sha256={"*=mux.dbc": "c" * 64}, source="drive1/can.log")
    assert paths["Mux"].read_bytes() == first


def _dbc_files() -> list[str]:
    site = Path(cantools.__file__).parent
    return sorted(glob.glob(str(REPO / "dbc" / "**" / "*.dbc"), recursive=True)
                  + glob.glob(str(site / "**" / "*.dbc"), recursive=True))


@pytest.mark.parametrize("path", _dbc_files() or [None])
def test_real_dbc_files_match_cantools(path: str | None) -> None:
    """The project's own DBCs (dbc/<vehicle>/*.dbc) and any DBC shipped with cantools, against cantools."""
    if path is None:
        pytest.skip("no dbc/<vehicle>/*.dbc in the project and no DBC fixtures shipped with cantools")
    d = load_dbc(path)
    rng = np.random.default_rng(7)
    compared = 0
    for msg in d.db.messages:
        if msg.is_container or msg.length == 0:
            continue
        compared += compare(d.db, msg, _payloads(msg.length, rng, 60), strict=d.strict)
    assert compared > 0


@pytest.mark.parametrize("names", [["can0"], ["can0", "vehicle_bus", ""], ["a", "a"], [""]])
def test_repeated_strings_equals_the_python_list(names):
    """The numpy-built large_string bus column holds names[codes[i]] in row i, whatever the name lengths."""
    import numpy as np
    import pyarrow as pa

    from pipeline.dbc.decode import repeated_strings

    rng = np.random.default_rng(len(names))
    codes = rng.integers(0, len(names), 1000)
    col = repeated_strings(names, codes, 1000)
    assert col.type == pa.large_string() and col.to_pylist() == [names[c] for c in codes]
    col.validate(full=True)
    assert repeated_strings(names, None, 7).to_pylist() == [names[0]] * 7
    assert repeated_strings(names, codes[:0], 0).to_pylist() == []
