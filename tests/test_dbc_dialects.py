"""DBC dialects (pipeline.dbc.dialects): each construct opendbc writes, normalised before cantools parses it.

The oracle is independent of the normaliser: for each dialect a hand-corrected copy of the same DBC text is
written here, cantools loads it (strictly), encodes payloads and decodes them; n2c's loader and decoder read
the dialect file and must give the same messages, attributes and decoded values, with a warning that names
each construct and its line. The four real opendbc files in ../shared/fixtures/dbc are corrected by literal
line edits in the test (tests skip where ../shared is absent, as in a user's clone).
"""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import numpy as np
import polars as pl
import pytest
from cantools.database.errors import DecodeError

from pipeline.dbc import cache, decode_frames, load_dbc, normalise_dbc
from pipeline.dbc.dialects import needs_normalising

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT.parent / "shared" / "fixtures" / "dbc"
HEADER = 'VERSION ""\n\nNS_ :\n\tCM_\n\tVAL_\n\tSIG_VALTYPE_\n\nBS_:\n\nBU_: ECU GW\n\n'


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _frames(rows: list[tuple[int, bool, bytes]]) -> pl.DataFrame:
    n = len(rows)
    return pl.DataFrame(
        {
            "t_ns": np.arange(n, dtype=np.int64),
            "bus": ["can0"] * n,
            "id": np.array([r[0] for r in rows], dtype=np.uint32),
            "extended": [r[1] for r in rows],
            "fd": [False] * n,
            "dlc": np.array([len(r[2]) for r in rows], dtype=np.uint8),
            "data": [r[2] for r in rows],
        },
        schema_overrides={"data": pl.Binary},
    )


def _signal_facts(s) -> tuple:
    return (s.name, s.start, s.length, s.byte_order, s.is_signed, s.is_float, s.scale, s.offset, s.minimum,
            s.maximum, s.unit, dict(s.choices or {}), s.comment, s.multiplexer_ids, s.is_multiplexer)


def _message_facts(m) -> tuple:
    return (m.name, m.frame_id, m.is_extended_frame, m.length, tuple(m.senders), m.cycle_time, m.comment,
            tuple(_signal_facts(s) for s in m.signals))


def _payloads(db, rng: np.random.Generator, n: int, *,
              strict_encode: bool = True) -> list[tuple[int, bool, bytes]]:
    """Random frames of every message: random signal values encoded by cantools from `db`."""
    rows = []
    for msg in db.messages:
        made = 0
        for _ in range(50 * n):  # a random multiplexer value may select no branch: draw again
            if made == n:
                break
            seed = bytes(rng.integers(0, 256, msg.length, dtype=np.uint8))
            try:
                values = msg.decode(seed, decode_choices=False)  # in-range values of every signal
                data = msg.encode(values, scaling=True, strict=False)
            except DecodeError:
                if msg.is_multiplexed():
                    continue
                if strict_encode:
                    raise
                data = seed  # a lenient message cantools cannot decode
            rows.append((msg.frame_id, msg.is_extended_frame, bytes(data)))
            made += 1
    return rows


def assert_decodes_like(dialect: Path, corrected_text: str, *, strict: bool = True, n: int = 40) -> None:
    """n2c (dialect file) == cantools (hand-corrected text): messages, attributes and decoded values."""
    oracle = cantools.database.load_string(corrected_text, database_format="dbc", strict=strict)
    loaded = load_dbc(dialect)
    assert loaded.strict is strict
    ours = {m.name: m for m in loaded.db.messages}
    assert sorted(ours) == sorted(m.name for m in oracle.messages)
    for m in oracle.messages:
        assert _message_facts(ours[m.name]) == _message_facts(m), m.name
    rows = _payloads(oracle, np.random.default_rng(7), n, strict_encode=strict)
    res = decode_frames(_frames(rows), loaded)
    for msg in oracle.messages:
        mine = [r for r in rows if (r[0], r[1]) == (msg.frame_id, msg.is_extended_frame)]
        try:
            want = [msg.decode(r[2], decode_choices=False) for r in mine]
        except DecodeError:  # a lenient message cantools itself cannot decode: tested in test_dbc_load
            continue
        table = res.tables[msg.name]
        assert table.height == len(mine), msg.name
        for sig in msg.signals:
            got = table[sig.name].to_list()
            exp = [w.get(sig.name) for w in want]  # None: a multiplexed signal its frame does not carry
            assert [type(v) for v in got] == [type(v) for v in exp], (msg.name, sig.name)
            assert all(a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))
                       for a, b in zip(got, exp, strict=True)), (msg.name, sig.name)


def _warnings(path: Path) -> list[str]:
    return list(load_dbc(path).warnings)


# ----------------------------------------------------------------------------------------------------
# One test per construct: dialect text, hand-corrected text, same decoding, a warning with the line
# ----------------------------------------------------------------------------------------------------

BODY = """BO_ 304 GAS: 8 ECU
 SG_ PEDAL : 7|16@0+ (0.01,0) [0|100] "%" GW
 SG_ COUNTER : 61|2@0+ (1,0) [0|3] "" GW

BO_ 316 SPEED: 8 ECU
 SG_ KPH : 0|16@1+ (0.01,-100) [-100|555.35] "km/h" GW
 SG_ GEAR : 16|3@1+ (1,0) [0|7] "" GW

"""


def test_message_comment_written_with_sg_and_no_signal_name(tmp_path: Path) -> None:
    dialect = HEADER + BODY + 'CM_ SG_ 304 "Seems to be platform-agnostic";\nCM_ SG_ 316 KPH "speed";\n'
    corrected = HEADER + BODY + 'CM_ BO_ 304 "Seems to be platform-agnostic";\nCM_ SG_ 316 KPH "speed";\n'
    with pytest.raises(Exception, match="Invalid syntax"):  # the premise: cantools rejects the dialect
        cantools.database.load_string(dialect, database_format="dbc", strict=False)
    p = _write(tmp_path, "sg.dbc", dialect)
    assert_decodes_like(p, corrected)
    (w,) = _warnings(p)
    assert w.startswith(f"{p}: line 20: ") and "CM_ SG_ <id>" in w and "CM_ BO_ <id>" in w
    assert load_dbc(p).db.get_message_by_name("GAS").comment == "Seems to be platform-agnostic"


def test_comment_without_bo_is_a_message_comment(tmp_path: Path) -> None:
    dialect = HEADER + BODY + 'CM_ 316 "wheel speed average";\nCM_ "a bus comment";\n'
    corrected = HEADER + BODY + 'CM_ BO_ 316 "wheel speed average";\nCM_ "a bus comment";\n'
    p = _write(tmp_path, "bare.dbc", dialect)
    assert_decodes_like(p, corrected)
    (w,) = _warnings(p)
    assert "line 20:" in w and "CM_ <id>" in w


EXT_DIALECT = HEADER + """BO_ 506855454 CAM_UNKNOWN_6: 8 ECU
 SG_ LANE : 7|8@0+ (0.5,-10) [-10|117.5] "m" GW
 SG_ MODE : 8|2@1+ (1,0) [0|3] "" GW
 SG_ TEMP : 32|32@1- (1,0) [0|0] "degC" GW

BO_ 1198 LKA: 8 ECU
 SG_ ACTIVE : 0|1@1+ (1,0) [0|1] "" GW

BO_ 2565866496 FLAGGED: 8 ECU
 SG_ RPM : 24|16@1+ (0.125,0) [0|8191.875] "rpm" GW

BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
CM_ BO_ 506855454 "camera status";
CM_ SG_ 506855454 LANE "lane offset";
BA_ "GenMsgCycleTime" BO_ 506855454 50;
BA_ "GenMsgCycleTime" BO_ 1198 20;
VAL_ 506855454 MODE 0 "off" 1 "lka" 2 "tja" ;
SIG_VALTYPE_ 506855454 TEMP : 1;
BO_TX_BU_ 506855454 : ECU,GW;
"""


def test_29bit_ids_without_the_extended_flag_and_every_reference(tmp_path: Path) -> None:
    flagged = str(506855454 | 0x80000000)
    corrected = EXT_DIALECT.replace("506855454", flagged)
    with pytest.raises(Exception, match="more than 11 bits"):
        cantools.database.load_string(EXT_DIALECT, database_format="dbc", strict=False)
    p = _write(tmp_path, "ext.dbc", EXT_DIALECT)
    assert_decodes_like(p, corrected)
    m = load_dbc(p).db.get_message_by_name("CAM_UNKNOWN_6")
    assert (m.frame_id, m.is_extended_frame, m.cycle_time, m.senders) == (0x1E36001E, True, 50, ["ECU", "GW"])
    assert m.get_signal_by_name("TEMP").is_float and m.get_signal_by_name("MODE").choices[2] == "tja"
    (w,) = _warnings(p)  # one warning for the id, listing the BO_ line and every reference
    assert "CAM_UNKNOWN_6" in w and "506855454 (0x1E36001E)" in w and flagged in w
    assert "lines 12, 25, 26, 27, 29, 30, 31" in w
    # the decoder finds the frames under their 29-bit id, extended
    res = decode_frames(_frames([(0x1E36001E, True, bytes(8)), (0x36001E & 0x7FF, False, bytes(8))]),
                        load_dbc(p))
    assert res.counts["CAM_UNKNOWN_6"].frames == 1 and res.unknown_frames == 1


def test_numbers_without_their_leading_zero(tmp_path: Path) -> None:
    dialect = HEADER + """BO_ 280 ECM_TRQ: 8 ECU
 SG_ TORQ_MAX : 4|13@0+ (.25,-500) [-500|1547.5] "NM" GW
 SG_ TORQ_MIN : 20|13@0+ (.25,-.5) [-.5|2047.25] "NM" GW
 SG_ SLOPE : 32|8@1- (-.5,+.75) [-63.25|64.75] "" GW
"""
    corrected = dialect.replace("(.25,-500)", "(0.25,-500)").replace("(.25,-.5) [-.5|", "(0.25,-0.5) [-0.5|")
    corrected = corrected.replace("(-.5,+.75)", "(-0.5,+0.75)")
    assert corrected != dialect
    p = _write(tmp_path, "zero.dbc", dialect)
    assert_decodes_like(p, corrected)
    (w,) = _warnings(p)
    assert "lines 13, 14, 15:" in w and ".25 read as 0.25" in w
    sig = load_dbc(p).db.get_message_by_name("ECM_TRQ").get_signal_by_name("SLOPE")
    assert (sig.scale, sig.offset) == (-0.5, 0.75)


def test_names_starting_with_a_digit_are_renamed_everywhere(tmp_path: Path) -> None:
    dialect = HEADER + """BO_ 1191 4a7MFC: 8 ECU
 SG_ 1ST_GEAR : 0|4@1+ (1,0) [0|15] "" GW
 SG_ LEVEL : 8|8@1+ (0.5,0) [0|127.5] "" GW

BO_ 854 356: 8 ECU
 SG_ X : 0|8@1+ (1,0) [0|255] "" GW

CM_ SG_ 1191 1ST_GEAR "the 1ST_GEAR text stays as written";
VAL_ 1191 1ST_GEAR 0 "N" 1 "first" ;
"""
    corrected = HEADER + """BO_ 1191 _4a7MFC: 8 ECU
 SG_ _1ST_GEAR : 0|4@1+ (1,0) [0|15] "" GW
 SG_ LEVEL : 8|8@1+ (0.5,0) [0|127.5] "" GW

BO_ 854 _356: 8 ECU
 SG_ X : 0|8@1+ (1,0) [0|255] "" GW

CM_ SG_ 1191 _1ST_GEAR "the 1ST_GEAR text stays as written";
VAL_ 1191 _1ST_GEAR 0 "N" 1 "first" ;
"""
    p = _write(tmp_path, "digits.dbc", dialect)
    assert_decodes_like(p, corrected)
    assert normalise_dbc(dialect).renames() == {"4a7MFC": "_4a7MFC", "356": "_356", "1ST_GEAR": "_1ST_GEAR"}
    ws = _warnings(p)
    assert len(ws) == 3
    assert any("line 12:" in w and "message name 4a7MFC" in w and "renamed _4a7MFC" in w for w in ws)
    assert any("line 16:" in w and "message name 356" in w and "renamed _356" in w for w in ws)
    assert any("lines 13, 19, 20:" in w and "signal name 1ST_GEAR" in w and "renamed _1ST_GEAR" in w
               for w in ws)


def test_a_new_name_never_takes_one_the_dbc_uses(tmp_path: Path) -> None:
    text = (HEADER + 'BO_ 5 _9X: 1 ECU\n SG_ A : 0|8@1+ (1,0) [0|255] "" GW\n\n'
                     'BO_ 6 9X: 1 ECU\n SG_ B : 0|8@1+ (1,0) [0|255] "" GW\n')
    assert normalise_dbc(text).renames() == {"9X": "__9X"}
    p = _write(tmp_path, "taken.dbc", text)
    assert [m.name for m in load_dbc(p).db.messages] == ["_9X", "__9X"]


def test_value_tables_without_their_semicolon(tmp_path: Path) -> None:
    body = HEADER + BODY
    dialect = (body + 'VAL_ 316 GEAR 0 "P" 1 "R" 2 "N" 3 "D"\nVAL_ 304 COUNTER 0 "a" 1 "b" ;\n'
               'VAL_TABLE_ Onoff 0 "off" 1 "on" // no ;\n'
               'BO_ 400 LATE: 2 ECU\n SG_ Z : 0|1@1+ (1,0) [0|1] "" GW\n\n'
               'VAL_ 400 Z 0 "zero"\n  1 "one"')
    corrected = (body + 'VAL_ 316 GEAR 0 "P" 1 "R" 2 "N" 3 "D";\nVAL_ 304 COUNTER 0 "a" 1 "b" ;\n'
                 'VAL_TABLE_ Onoff 0 "off" 1 "on"; // no ;\n'
                 'BO_ 400 LATE: 2 ECU\n SG_ Z : 0|1@1+ (1,0) [0|1] "" GW\n\n'
                 'VAL_ 400 Z 0 "zero"\n  1 "one";')
    with pytest.raises(Exception, match="Invalid syntax"):
        cantools.database.load_string(dialect, database_format="dbc", strict=False)
    p = _write(tmp_path, "semi.dbc", dialect)
    assert_decodes_like(p, corrected)
    assert normalise_dbc(dialect).text == corrected
    ws = _warnings(p)
    assert len(ws) == 2
    assert any("lines 20, 27:" in w and "VAL_ statement without its closing ';'" in w for w in ws)
    assert any("line 22:" in w and "VAL_TABLE_ statement without its closing ';'" in w for w in ws)


def test_value_statements_for_missing_signals_are_dropped(tmp_path: Path) -> None:
    """Only a full scan finds these: the quick test clears the file, cantools rejects it, n2c retries."""
    dialect = (HEADER + BODY + 'VAL_ 304 COUNTER 0 "a" 1 "b" ;\nVAL_ 304 CRUISE_STATE 0 "Off" 1 "CC On" ;\n'
               '\nVAL_ 999 GONE 0 "x" ;\nSIG_VALTYPE_ 316 NOPE : 1;\n')
    corrected = HEADER + BODY + 'VAL_ 304 COUNTER 0 "a" 1 "b" ;\n'
    assert not needs_normalising(dialect)
    with pytest.raises(Exception, match="unused VAL_"):
        cantools.database.load_string(dialect, database_format="dbc", strict=False)
    p = _write(tmp_path, "orphan.dbc", dialect)
    assert_decodes_like(p, corrected)
    ws = _warnings(p)
    assert len(ws) == 3
    assert any(w.startswith(f"{p}: line 21:") and "304 has no signal CRUISE_STATE" in w for w in ws)
    assert any("line 23:" in w and "no message has the id 999" in w for w in ws)
    assert any("line 24:" in w and "SIG_VALTYPE_ 316 NOPE" in w for w in ws)
    # the blanked statement keeps its line breaks: the file's line numbers still hold
    assert normalise_dbc(dialect, force=True).text.count("\n") == dialect.count("\n")


def test_strings_and_line_comments_are_never_rewritten(tmp_path: Path) -> None:
    tricky = ('first line CM_ SG_ 304 \\"x\\";\nBO_ 506855454 FAKE: 8 ECU\n SG_ 3ABC : 0|8@1+ (.5,0)\n'
              'CM_ 12 \\"y\\"\nVAL_ 304 PEDAL 0 \\"a\\"\n  .5 and 4a7MFC')
    dialect = (HEADER + BODY.replace("(0.01,0)", "(.01,0)")
               + f'CM_ BO_ 304 "{tricky}";\n// .5 CM_ 12 "x" 3ABC VAL_ 304 PEDAL 0 "a"\n'
                 'CM_ SG_ 316 KPH "a\n.5";\n')
    corrected = (HEADER + BODY
                 + f'CM_ BO_ 304 "{tricky}";\n// .5 CM_ 12 "x" 3ABC VAL_ 304 PEDAL 0 "a"\n'
                   'CM_ SG_ 316 KPH "a\n.5";\n')
    norm = normalise_dbc(dialect)
    assert norm.text == corrected  # exactly one rewrite: the factor of PEDAL
    assert [r.line for r in norm.rewrites] == [13]
    p = _write(tmp_path, "strings.dbc", dialect)
    assert_decodes_like(p, corrected)
    db = load_dbc(p).db
    assert db.get_message_by_name("GAS").comment == tricky.replace('\\"', '"')
    assert db.get_message_by_name("SPEED").get_signal_by_name("KPH").comment == "a\n.5"


def test_crlf_line_endings(tmp_path: Path) -> None:
    dialect = (HEADER + BODY
               + 'CM_ SG_ 304 "c";\nVAL_ 316 GEAR 0 "P"\nVAL_ 304 COUNTER 0 "a" ;\n').replace("\n", "\r\n")
    corrected = (HEADER + BODY
                 + 'CM_ BO_ 304 "c";\nVAL_ 316 GEAR 0 "P";\nVAL_ 304 COUNTER 0 "a" ;\n').replace("\n", "\r\n")
    assert normalise_dbc(dialect).text == corrected
    p = tmp_path / "crlf.dbc"
    p.write_bytes(dialect.encode())
    assert_decodes_like(p, corrected)


def _bus_comments(db) -> list:
    return [b.comment for b in db.buses]


def test_comments_without_their_semicolon(tmp_path: Path) -> None:
    """opendbc's chrysler_ram_*_generated.dbc: ``CM_ "Generated from _stellantis_common.dbc"`` has no ';'."""
    dialect = ('CM_ "AUTOGENERATED FILE, DO NOT EDIT";\n' + HEADER + 'CM_ "Generated from _common.dbc"\n\n'
               + BODY + 'CM_ SG_ 316 KPH "wheel\nspeed"\nCM_ BO_ 304 "gas" // no ;\n'
               'VAL_ 316 GEAR 0 "P" 1 "R" ;\nCM_ SG_ 304 PEDAL "a ; in the text";\nCM_ "last"')
    corrected = ('CM_ "AUTOGENERATED FILE, DO NOT EDIT";\n' + HEADER + 'CM_ "Generated from _common.dbc";\n\n'
                 + BODY + 'CM_ SG_ 316 KPH "wheel\nspeed";\nCM_ BO_ 304 "gas"; // no ;\n'
                 'VAL_ 316 GEAR 0 "P" 1 "R" ;\nCM_ SG_ 304 PEDAL "a ; in the text";\nCM_ "last";')
    with pytest.raises(Exception, match="Invalid syntax"):
        cantools.database.load_string(dialect, database_format="dbc", strict=False)
    assert normalise_dbc(dialect).text == corrected
    p = _write(tmp_path, "cm.dbc", dialect)
    assert_decodes_like(p, corrected)
    (w,) = _warnings(p)  # the NS_ list's CM_ (line 5) and the CM_ with its ';' are left alone
    assert w == (f"{p}: lines 13, 24, 25, 28: DBC dialect: CM_ statement without its closing ';' (the next "
                 "statement, or the file's end, follows), ';' added")
    db = load_dbc(p).db
    assert _bus_comments(db) == _bus_comments(cantools.database.load_string(corrected)) == [
        "AUTOGENERATED FILE, DO NOT EDITGenerated from _common.dbclast"]
    assert db.get_message_by_name("SPEED").get_signal_by_name("KPH").comment == "wheel\nspeed"
    assert db.get_message_by_name("GAS").comment == "gas"


def test_a_comment_the_quick_test_misses_is_found_by_the_full_scan(tmp_path: Path) -> None:
    dialect = HEADER + BODY + 'CM_ SG_ 304 PEDAL "a;b"\nCM_ BO_ 316 "c";\n'
    assert not needs_normalising(dialect)  # its line has a ';' (in the string)
    p = _write(tmp_path, "quick.dbc", dialect)
    assert_decodes_like(p, dialect.replace('"a;b"', '"a;b";'))
    (w,) = _warnings(p)
    assert "line 20: DBC dialect: CM_ statement without its closing ';'" in w


def test_bus_comments_between_messages_stay_bus_comments(tmp_path: Path) -> None:
    """opendbc's toyota_radar_dsu_tssp.dbc: ``CM_ "Front target"`` (no ';') right above ``BO_ 1664``."""
    late = 'BO_ 400 LATE: 2 ECU\n SG_ Z : 0|1@1+ (1,0) [0|1] "" GW\n'
    dialect = (HEADER + BODY.replace("\n\nBO_ 316", '\n\nCM_ "Front target"\nBO_ 316')
               + 'CM_ "ok";\nCM_ "Left target"\n' + late + 'CM_ "after the last message"\n')
    corrected = (HEADER + BODY.replace("\n\nBO_ 316", '\n\nCM_ "Front target";\nBO_ 316')
                 + 'CM_ "ok";\nCM_ "Left target";\n' + late + 'CM_ "after the last message";\n')
    with pytest.raises(Exception, match="Invalid syntax"):
        cantools.database.load_string(dialect, database_format="dbc", strict=False)
    assert normalise_dbc(dialect).text == corrected
    p = _write(tmp_path, "between.dbc", dialect)
    assert_decodes_like(p, corrected)  # no message gets a comment
    ws = _warnings(p)
    assert len(ws) == 2
    assert any(w.startswith(f"{p}: lines 16, 22: DBC dialect: CM_ statement without its closing ';'")
               and "between two messages" in w and "comment of the bus" in w for w in ws)
    assert any("line 25:" in w and "between two" not in w for w in ws)
    assert _bus_comments(load_dbc(p).db) == ["Front targetokLeft targetafter the last message"]
    # with its ';' a comment between messages is valid DBC: untouched
    valid = HEADER + BODY.replace("\n\nBO_ 316", '\n\nCM_ "Front target";\nBO_ 316')
    cantools.database.load_string(valid, database_format="dbc", strict=True)
    assert not normalise_dbc(valid, force=True).changed


# Toyota's reference DBC (opendbc's toyota_2017_ref_pt.dbc) writes 32 ids 0x40000000 | byte << 16 | 11-bit id
TAGGED = HEADER + """BO_ 1075840528 MET1S01_20: 8 ECU
 SG_ MET01_ID : 7|8@0+ (1,0) [0|255] "" GW
 SG_ MET_SPD : 23|8@0+ (1,0) [0|255] "km/h" GW
 SG_ UNIT_0 : 63|3@0+ (1,0) [0|7] "" GW

BO_ 1074791968 BDB1S01_10: 8 ECU
 SG_ BDB01_ID : 7|8@0+ (1,0) [0|255] "" GW
 SG_ PKB_BDB : 60|1@0+ (1,0) [0|1] "" GW

BO_ 1196 ABG1D50: 8 ECU
 SG_ DRABG01 : 7|8@0+ (1,0) [0|255] "" GW

CM_ BO_ 1075840528 "meter";
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 1075840528 100;
VAL_ 1074791968 PKB_BDB 0 "off" 1 "on" ;
"""


def test_ids_above_29_bits_are_read_as_their_11_bit_id(tmp_path: Path) -> None:
    corrected = TAGGED.replace("1075840528", "1552").replace("1074791968", "1568")  # 0x610, 0x620
    with pytest.raises(Exception, match="more than 11 bits"):
        cantools.database.load_string(TAGGED, database_format="dbc", strict=False)
    assert normalise_dbc(TAGGED).text == corrected
    p = _write(tmp_path, "tagged.dbc", TAGGED)
    assert_decodes_like(p, corrected)
    m = load_dbc(p).db.get_message_by_name("MET1S01_20")
    assert (m.frame_id, m.is_extended_frame, m.cycle_time, m.comment) == (0x610, False, 100, "meter")
    ws = _warnings(p)  # one per id, listing the BO_ line and every reference
    assert len(ws) == 2
    assert any(w.startswith(f"{p}: lines 12, 24, 27: DBC dialect: message MET1S01_20: id above 29 bits: "
                            "1075840528 (0x40200610 = 0x40000000 | 0x20 << 16 | 0x610) read as the standard "
                            "id 1552 (0x610)") for w in ws)
    assert any("lines 17, 28:" in w and "BDB1S01_10" in w and "0x620" in w for w in ws)
    # frames come as standard frames of the 11-bit id; nothing matches the id as written
    rows = [(0x610, False, bytes(8)), (0x620, False, bytes(8)), (0x40200610 & 0x1FFFFFFF, True, bytes(8))]
    res = decode_frames(_frames(rows), load_dbc(p))
    assert res.counts["MET1S01_20"].frames == 1 and res.counts["BDB1S01_10"].frames == 1
    assert res.unknown_frames == 1


@pytest.mark.parametrize("text", [
    TAGGED.replace("BO_ 1196 ABG1D50", "BO_ 1552 ABG1D50"),  # its 11-bit id is another message's
    TAGGED.replace("1074791968", str(0x40300610)),  # two tagged ids, one 11-bit id: the second stays
    TAGGED.replace("1074791968", str(0x40100E20)),  # not the form (bit 11 set)
    TAGGED.replace("1074791968", str(0x7FFFFFFF)),
])
def test_other_ids_above_29_bits_stay_errors(tmp_path: Path, text: str) -> None:
    with pytest.raises(ValueError, match="more than 11 bits"):
        load_dbc(_write(tmp_path, "bad.dbc", text))


def test_vectors_independent_signals_message_is_untouched(tmp_path: Path) -> None:
    """Vector writes the holder of unassigned signals with the id 0x40000000; cantools skips it."""
    text = (HEADER + BODY + 'BO_ 1073741824 VECTOR__INDEPENDENT_SIG_MSG: 0 Vector__XXX\n'
            ' SG_ FREE : 0|8@1+ (1,0) [0|0] "" Vector__XXX\n\nCM_ SG_ 1073741824 FREE "unassigned";\n')
    cantools.database.load_string(text, database_format="dbc", strict=True)  # the premise
    assert not normalise_dbc(text, force=True).changed
    d = load_dbc(_write(tmp_path, "indep.dbc", text))
    assert d.strict and d.warnings == () and [m.name for m in d.db.messages] == ["GAS", "SPEED"]


# ----------------------------------------------------------------------------------------------------
# Strictly valid DBCs: untouched, loaded exactly as before
# ----------------------------------------------------------------------------------------------------

VALID = HEADER + BODY + """BO_ 2565866496 EEC1: 8 ECU
 SG_ Rpm : 24|16@1+ (0.125,0) [0|8031.875] "rpm" GW
 SG_ Mux M : 0|2@1+ (1,0) [0|3] "" GW
 SG_ A m0 : 8|8@1+ (0.5,-0.25) [-0.25|127.25] "" GW
 SG_ B m1 : 8|8@1- (1e-3,1.5E2) [0|0] "" GW

CM_ BO_ 304 "multi-line
comment: BO_ 506855454 X: CM_ 12 .5";
BA_DEF_ SG_ "GenSigStartValue" FLOAT -3.4E+038 3.4E+038;
VAL_ 316 GEAR 0 "P" 1 "R"
  2 "N" ;
VAL_TABLE_ Gears 0 "P" 1 "R" ;
"""


def test_strictly_valid_dbcs_are_untouched() -> None:
    texts = [VALID] + [p.read_text(encoding="utf-8") for p in sorted(ROOT.glob("dbc/**/*.dbc"))]
    assert len(texts) >= 2
    for text in texts:
        cantools.database.load_string(text, database_format="dbc", strict=True)  # the premise
        for force in (False, True):
            norm = normalise_dbc(text, force=force)
            assert norm.text is text and not norm.changed and norm.rewrites == ()
    kia = ROOT / "dbc" / "kia_soul_ev" / "kia_soul_ev.dbc"
    assert not needs_normalising(kia.read_text())  # the quick test: no masked scan for the shipped DBC


def test_strictly_valid_dbc_loads_exactly_as_cantools_loads_it(tmp_path: Path) -> None:
    p = _write(tmp_path, "valid.dbc", VALID)
    d = load_dbc(p)
    assert d.strict and d.warnings == ()
    ref = cantools.database.load_file(p, strict=True)
    assert [_message_facts(m) for m in d.db.messages] == [_message_facts(m) for m in ref.messages]
    assert d.db.as_dbc_string() == ref.as_dbc_string()


def test_line_numbers_of_a_rejected_file_point_into_the_file(tmp_path: Path) -> None:
    # a normalised file that cantools still rejects: its error names the line of the original file
    text = HEADER + BODY.replace("(0.01,0)", "(.01,0)") + "BO_ 7 BROKEN 8 ECU\n"
    p = _write(tmp_path, "broken.dbc", text)
    with pytest.raises(ValueError, match=r"broken\.dbc.*line 20"):
        load_dbc(p)


def test_cache_keys_on_the_normalised_text(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("N2C_CACHE_DIR", str(tmp_path / "cache"))
    keys: list[tuple] = []
    real = cache.cache_key
    monkeypatch.setattr(cache, "cache_key", lambda *a: keys.append(a) or real(*a))
    p = _write(tmp_path, "ext.dbc", EXT_DIALECT)
    fresh = load_dbc(p)
    cached = load_dbc(p)
    assert fresh.database is not None and cached.database is None  # the second load is a cache hit
    assert cached.warnings == fresh.warnings and len(cached.warnings) == 1
    assert keys[0][3] == normalise_dbc(EXT_DIALECT).text  # the key includes the text cantools parsed
    raw = p.read_bytes()
    assert real(raw, str(p), "utf-8", keys[0][3]) != real(raw, str(p), "utf-8")
    assert real(raw, str(p), "utf-8", keys[0][3] + " ") != real(raw, str(p), "utf-8", keys[0][3])
    rows = _payloads(fresh.db, np.random.default_rng(3), 20)
    a, b = decode_frames(_frames(rows), fresh), decode_frames(_frames(rows), cached)
    for name in a.tables:
        assert a.tables[name].equals(b.tables[name], null_equal=True), name
    assert [m.name for m in cached.db.messages] == [m.name for m in fresh.db.messages]  # parsed on demand
    # a valid DBC: no normalised text in its key, i.e. keyed as before
    keys.clear()
    load_dbc(_write(tmp_path, "valid.dbc", VALID))
    assert len(keys[0]) == 4 and keys[0][3] is None


def test_orphan_value_tables_through_the_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("N2C_CACHE_DIR", str(tmp_path / "cache"))
    text = HEADER + BODY + 'VAL_ 304 NOPE 0 "a" ;\n'
    p = _write(tmp_path, "orphan.dbc", text)
    fresh, cached = load_dbc(p), load_dbc(p)
    assert cached.database is None and cached.warnings == fresh.warnings
    assert [m.name for m in cached.db.messages] == ["GAS", "SPEED"]  # the lazy parse retries the same way


# ----------------------------------------------------------------------------------------------------
# The four real opendbc files (../shared/fixtures/dbc; skipped where absent)
# ----------------------------------------------------------------------------------------------------

def _fixture(name: str) -> Path:
    p = FIXTURES / name
    if not p.is_file():
        pytest.skip(f"{p} not present (the shared fixtures are not part of a clone)")
    return p


def _blank_line(text: str, line: int) -> str:
    lines = text.split("\n")
    lines[line - 1] = ""
    return "\n".join(lines)


# name -> (hand corrections as literal (old, new) edits, strict after normalising, warning fragments)
FIXTURE_CASES = {
    "acura_ilx_2016_can_generated.dbc": (
        [('CM_ SG_ 304 "Seems', 'CM_ BO_ 304 "Seems'), ('CM_ SG_ 316 "Should', 'CM_ BO_ 316 "Should')],
        True, ["lines 210, 211: DBC dialect: message comment written CM_ SG_ <id>"],
    ),
    "chrysler_pacifica_2017_hybrid_generated.dbc": (
        [("(.25,-500)", "(0.25,-500)"), ('0 "NONE"\nVAL_ 368', '0 "NONE";\nVAL_ 368'), (362, None)],
        True, ["lines 20, 21: DBC dialect: number written without its leading zero",
               "line 182: DBC dialect: VAL_ statement without its closing ';'",
               "line 362: DBC dialect: VAL_ 501 CRUISE_STATE: message 501 has no signal CRUISE_STATE"],
    ),
    "fca_giorgio.dbc": (
        [("BO_ 506855454 CAM_UNKNOWN_6", "BO_ 2654339102 CAM_UNKNOWN_6")],
        True, ["line 228: DBC dialect: message CAM_UNKNOWN_6: 29-bit id written without the extended flag"],
    ),
    "toyota_nodsu_pt_generated.dbc": (
        [], False, ["not a strictly valid DBC", "The signals PCS_TEMP and SET_ME_X10 are overlapping in "
                    "message PCS_HUD", "strict=False"],
    ),
}


@pytest.mark.parametrize("name", sorted(FIXTURE_CASES))
def test_opendbc_fixtures_load_with_their_warnings_and_decode_like_corrected_copies(name: str) -> None:
    p = _fixture(name)
    edits, strict, fragments = FIXTURE_CASES[name]
    text = p.read_text(encoding="utf-8")
    with pytest.raises(Exception):  # noqa: B017 - the premise: cantools refuses (the toyota file: strictly)
        cantools.database.load_file(p, strict=True)
    corrected = text
    for old, new in edits:
        if isinstance(old, int):
            corrected = _blank_line(corrected, old)
        else:
            assert old in corrected, old
            corrected = corrected.replace(old, new)
    ws = _warnings(p)
    assert len(ws) == len(fragments) if strict else len(ws) >= 1
    for frag in fragments:
        assert any(frag in w for w in ws), (frag, ws)
    assert all(w.startswith(f"{p}: ") for w in ws)
    assert_decodes_like(p, corrected, strict=strict, n=8)
