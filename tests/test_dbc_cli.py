"""`n2c dbc check|show` through pipeline.cli.main: what each file loads as, its warnings with their lines,
the exit status, the JSON for scripts, and the message / signal tables (values compared with cantools'
own load)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from pipeline.cli import main

ROOT = Path(__file__).resolve().parents[1]
KIA = ROOT / "dbc" / "kia_soul_ev" / "kia_soul_ev.dbc"
FIXTURES = ROOT.parent / "shared" / "fixtures" / "dbc"
HEADER = 'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: ECU GW\n\n'

OVERLAP = HEADER + """BO_ 256 Overlap: 8 ECU
 SG_ Wide : 0|16@1+ (1,0) [0|65535] "" GW
 SG_ Inner : 8|8@1+ (0.5,0) [0|127.5] "bar" GW
 SG_ Far : 40|8@1+ (1,0) [0|255] "" GW
 SG_ Near : 44|8@1+ (1,0) [0|255] "" GW
"""

DIALECT = HEADER + """BO_ 506855454 CAM: 8 ECU
 SG_ LANE : 7|8@0+ (.5,-10) [-10|117.5] "m" GW

CM_ SG_ 506855454 "camera";
"""

MUX = HEADER + """BO_ 2565866496 EEC1: 8 ECU
 SG_ Mux M : 0|2@1+ (1,0) [0|3] "" GW
 SG_ A m0 : 8|8@1- (0.5,-0.25) [-64.25|63.25] "deg" GW
 SG_ B m1 : 8|16@0+ (0.001,0) [0|65.535] "" GW

BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_ "GenMsgCycleTime" BO_ 2565866496 100;
VAL_ 2565866496 Mux 0 "angle" 1 "speed" ;
"""


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_check_reports_each_file_and_exits_0_when_all_load(tmp_path, capsys) -> None:
    overlap, dialect = _write(tmp_path, "overlap.dbc", OVERLAP), _write(tmp_path, "dialect.dbc", DIALECT)
    rc, out, err = _run(capsys, "dbc", "check", str(KIA), str(overlap), str(dialect))
    assert rc == 0 and err == ""
    lines = out.splitlines()
    ref = cantools.database.load_file(KIA)
    n_signals = sum(len(m.signals) for m in ref.messages)
    assert lines[0] == f"{KIA}: OK: {len(ref.messages)} messages, {n_signals} signals, strict"
    i = lines.index(f"{overlap}: OK: 1 messages, 4 signals, lenient (strict=False)")
    # cantools names one pair; the warning carries the message's line, the overlap lines list every pair
    assert re.match(
        r"  warning: line 9: not a strictly valid DBC \(.*overlapping in message Overlap", lines[i + 1]
    )
    assert lines[i + 2] == "  overlap: line 9: message Overlap: Far & Near, Inner & Wide"
    j = lines.index(f"{dialect}: OK: 1 messages, 1 signals, strict, dialect normalised")
    assert lines[j + 1].startswith("  warning: lines 9, 12: DBC dialect: message CAM: 29-bit id")
    assert lines[j + 2].startswith("  warning: line 10: DBC dialect: number written without its leading zero")
    assert lines[j + 3].startswith("  warning: line 12: DBC dialect: message comment written CM_ SG_")
    assert lines[-1] == "3 file(s): 3 loaded (2 strict, 1 lenient), 0 failed"


def test_check_exits_2_with_the_reason_when_a_file_does_not_load(tmp_path, capsys) -> None:
    bad = _write(tmp_path, "garbage.dbc", "BO_ this is not a dbc {{{\n")
    missing = tmp_path / "missing.dbc"
    rc, out, err = _run(capsys, "dbc", "check", str(KIA), str(bad), str(missing))
    assert rc == 2
    assert re.search(
        rf"^{re.escape(str(bad))}: FAILED: DBC file .* cannot be parsed by cantools: .*Invalid syntax",
        out, re.M,
    )
    assert f"{missing}: FAILED: DBC file '{missing}' not found" in out
    assert out.splitlines()[-1] == "3 file(s): 1 loaded (1 strict, 0 lenient), 2 failed"
    assert (err.startswith("n2c dbc: error: 2 of 3 file(s) cannot be loaded: DBC file")
            and err.count("\n") == 1)


def test_check_json_is_a_list_of_per_file_objects(tmp_path, capsys) -> None:
    overlap, bad = _write(tmp_path, "overlap.dbc", OVERLAP), _write(tmp_path, "bad.dbc", "nonsense\n")
    rc, out, _ = _run(capsys, "dbc", "check", "--json", str(overlap), str(KIA), str(bad))
    assert rc == 2
    reports = json.loads(out)
    assert [r["path"] for r in reports] == [str(overlap), str(KIA), str(bad)]
    o, k, b = reports
    assert (o["ok"], o["strict"], o["messages"], o["signals"]) == (True, False, 1, 4)
    assert o["warnings"][0]["line"] == "line 9" and "overlapping" in o["warnings"][0]["text"]
    assert o["overlaps"] == [
        {"message": "Overlap", "line": 9, "signals": [["Far", "Near"], ["Inner", "Wide"]]}
    ]
    assert (k["ok"], k["strict"], k["warnings"], k["overlaps"], k["error"]) == (True, True, [], [], None)
    assert len(k["sha256"]) == 64
    assert b["ok"] is False and "bad.dbc" in b["error"] and b["messages"] == 0


def test_show_lists_the_messages_as_aligned_text(tmp_path, capsys) -> None:
    rc, out, err = _run(capsys, "dbc", "show", str(KIA))
    assert rc == 0 and err == ""
    lines = out.splitlines()
    ref = cantools.database.load_file(KIA)
    assert lines[0].startswith(f"{KIA}: {len(ref.messages)} messages")
    header, rows = lines[1], lines[2:]
    assert header.split() == ["ID", "EXTENDED", "LENGTH", "CYCLE", "SIGNALS", "NAME", "SENDERS"]
    assert len(rows) == len(ref.messages)
    name_col = header.index("NAME")
    by_name = {row[name_col:].split()[0]: row for row in rows}
    for m in ref.messages:
        cells = by_name[m.name].split()
        cycle = [f"{m.cycle_time}", "ms"] if m.cycle_time else ["-"]
        want = [f"0x{m.frame_id:X}", "yes" if m.is_extended_frame else "no", str(m.length), *cycle,
                str(len(m.signals)), m.name, ",".join(m.senders)]
        assert cells == want, m.name
        assert by_name[m.name].index(m.name) == name_col  # aligned
    esp = cantools.database.load_file(KIA).get_message_by_name("ESP12")
    assert esp.cycle_time == 10 and "0x220  no" in by_name["ESP12"]


def test_show_one_message_by_name_or_id_lists_its_signals(tmp_path, capsys) -> None:
    rc, by_name, _ = _run(capsys, "dbc", "show", str(KIA), "ESP12")
    rc2, by_id, _ = _run(capsys, "dbc", "show", str(KIA), "0x220")
    rc3, by_dec, _ = _run(capsys, "dbc", "show", str(KIA), "544")
    assert rc == rc2 == rc3 == 0 and by_name == by_id == by_dec
    lines = by_name.splitlines()
    assert lines[0] == "ESP12: id 0x220 (standard), 8 bytes, cycle 10 ms, senders ESC, 14 signals"
    hdr = next(i for i, line in enumerate(lines) if line.startswith("SIGNAL"))
    assert lines[hdr].split() == ["SIGNAL", "START", "LENGTH", "ORDER", "TYPE", "FACTOR", "OFFSET", "MIN",
                                  "MAX", "UNIT", "CHOICES"]
    rows = {line.split()[0]: line.split() for line in lines[hdr + 1:]}
    msg = cantools.database.load_file(KIA).get_message_by_name("ESP12")
    assert len(rows) == len(msg.signals)
    yaw = msg.get_signal_by_name("YAW_RATE")
    assert rows["YAW_RATE"] == [
        "YAW_RATE", str(yaw.start), str(yaw.length), "little", "unsigned", repr(yaw.scale),
        repr(yaw.offset), repr(yaw.minimum), repr(yaw.maximum), yaw.unit, "-"
    ]


def test_show_multiplexed_extended_message_with_choices(tmp_path, capsys) -> None:
    p = _write(tmp_path, "mux.dbc", MUX)
    rc, out, _ = _run(capsys, "dbc", "show", str(p), "EEC1")
    assert rc == 0
    lines = out.splitlines()
    assert lines[0] == "EEC1: id 0x18F00400 (extended), 8 bytes, cycle 100 ms, senders ECU, 3 signals"
    assert lines[1].split() == ["SIGNAL", "START", "LENGTH", "ORDER", "TYPE", "FACTOR", "OFFSET", "MIN",
                                "MAX", "UNIT", "MUX", "CHOICES"]
    rows = {line.split()[0]: line.split() for line in lines[2:]}
    assert rows["Mux"] == [
        "Mux", "0", "2", "little", "unsigned", "1", "0", "0", "3", "-", "M", "0=angle", "1=speed"
    ]
    assert rows["A"] == [
        "A", "8", "8", "little", "signed", "0.5", "-0.25", "-64.25", "63.25", "deg", "0", "-"
    ]
    assert rows["B"] == ["B", "8", "16", "big", "unsigned", "0.001", "0", "0", "65.535", "-", "1", "-"]
    rc, out, _ = _run(capsys, "dbc", "show", str(p), "0x18F00400")
    assert rc == 0 and out.splitlines()[0].startswith("EEC1: id 0x18F00400 (extended)")


def test_show_errors_are_one_line_and_exit_2(tmp_path, capsys) -> None:
    rc, out, err = _run(capsys, "dbc", "show", str(KIA), "ESP21")
    assert rc == 2 and out == ""
    assert err == "n2c dbc: error: no message 'ESP21' in the DBC (did you mean ESP12?)\n"
    rc, _, err = _run(capsys, "dbc", "show", str(KIA), "0x7FE")
    assert rc == 2 and err == "n2c dbc: error: no message with id 0x7FE in the DBC\n"
    rc, _, err = _run(capsys, "dbc", "show", str(tmp_path / "nope.dbc"))
    assert rc == 2 and "nope.dbc' not found" in err


def test_show_prints_the_loader_warnings_on_stderr(tmp_path, capsys) -> None:
    p = _write(tmp_path, "dialect.dbc", DIALECT)
    rc, out, err = _run(capsys, "dbc", "show", str(p), "CAM")
    assert rc == 0 and out.startswith("CAM: id 0x1E36001E (extended), 8 bytes")
    assert err.count("warning: ") == 3 and "lines 9, 12: DBC dialect" in err


def test_dbc_help_imports_nothing_heavy() -> None:
    code = ("import sys\nfrom pipeline.cli import main\n"
            "try:\n    main(['dbc', 'check', '--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('numpy', 'pyarrow', 'polars', 'cantools') if m in sys.modules))")
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    assert out.strip().splitlines()[-1] == "[]"


# name -> (strict, what its warnings say)
FIXTURES_EXPECTED = {
    "acura_ilx_2016_can_generated.dbc": (True, [
        "lines 210, 211: DBC dialect: message comment written CM_ SG_"]),
    "chrysler_pacifica_2017_hybrid_generated.dbc": (True, [
        "lines 20, 21: DBC dialect: number written without its leading zero",
        "line 182: DBC dialect: VAL_ statement without its closing ';'",
        "line 362: DBC dialect: VAL_ 501 CRUISE_STATE: message 501 has no signal CRUISE_STATE"]),
    "fca_giorgio.dbc": (True, ["line 228: DBC dialect: message CAM_UNKNOWN_6: 29-bit id written without"]),
    "toyota_nodsu_pt_generated.dbc": (False, ["line 237: not a strictly valid DBC"]),
}


def test_check_the_opendbc_fixtures(capsys) -> None:
    files = [FIXTURES / name for name in sorted(FIXTURES_EXPECTED)]
    if not all(f.is_file() for f in files):
        pytest.skip(f"{FIXTURES} not present (the shared fixtures are not part of a clone)")
    rc, out, _ = _run(capsys, "dbc", "check", "--json", *map(str, files))
    assert rc == 0
    for rep, f in zip(json.loads(out), files, strict=True):
        strict, fragments = FIXTURES_EXPECTED[f.name]
        assert rep["ok"] and rep["strict"] is strict
        said = [f"{w['line']}: {w['text']}" for w in rep["warnings"]]
        assert len(said) == len(fragments), said
        for frag in fragments:
            assert any(s.startswith(frag) for s in said), (frag, said)
        ref = cantools.database.load_file(f, strict=False) if not strict else None
        if ref is not None:
            assert rep["messages"] == len(ref.messages)
    toyota = json.loads(out)[-1]
    assert toyota["overlaps"] == [{"message": "PCS_HUD", "line": 237, "signals": [
        ["FRD_ADJ", "PCS_SENSITIVITY"], ["PCS_DUST", "SET_ME_X10"], ["PCS_TEMP", "SET_ME_X10"]]}]
