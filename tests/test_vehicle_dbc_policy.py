"""Vehicle maps load their DBCs as every n2c stage does (pipeline.dbc.load_dbc): a map over a DBC that loads
only with strict=False, or only after its dialect is normalised, passes `n2c vehicle check` with the loader's
warning printed, unless a channel of the map reads one of the overlapping signals.

The DBCs are the shipped KIA DBC with one deliberate edit each, so the expected outcome is known: an added
signal that shares bits with a signal the map does not use (passes), one that shares bits with a mapped
signal (fails naming channel, signal and message), the same DBC in opendbc's dialect (passes).
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import cantools
import pytest

from pipeline.cli import main
from pipeline.project.vehicle_check import check_vehicle
from pipeline.vehicle.signal_map import load_vehicle

ROOT = Path(__file__).resolve().parents[1]
KIA_DIR = ROOT / "dbc" / "kia_soul_ev"
KIA_DBC = KIA_DIR / "kia_soul_ev.dbc"
ESP12_LAST = ' SG_ ESP12_Checksum : 60|4@1+ (1,0) [0|15] "" OSCC_HOST\n'


def _vehicle(tmp_path: Path, dbc_text: str) -> Path:
    """A vehicle folder: the KIA map and `dbc_text` as its kia_soul_ev.dbc."""
    d = tmp_path / "veh"
    d.mkdir()
    shutil.copy(KIA_DIR / "vehicle.yaml", d / "vehicle.yaml")
    (d / "kia_soul_ev.dbc").write_text(dbc_text, encoding="utf-8")
    return d


def _with_signal(line: str) -> str:
    text = KIA_DBC.read_text(encoding="utf-8")
    assert ESP12_LAST in text
    return text.replace(ESP12_LAST, ESP12_LAST + line)


def _check(capsys: pytest.CaptureFixture[str], folder: Path) -> tuple[int, str]:
    rc = main(["vehicle", "check", str(folder)])
    return rc, capsys.readouterr().out


def test_map_over_a_lenient_dbc_passes_with_the_overlap_warning(tmp_path, capsys) -> None:
    # EXTRA shares bits 11..12 with LAT_ACCEL_STAT and LAT_ACCEL_DIAG, which the map does not use
    text = _with_signal(' SG_ EXTRA : 11|2@1+ (1,0) [0|3] "" OSCC_HOST\n')
    with pytest.raises(Exception, match="overlapping"):  # the premise: cantools' strict load refuses it
        cantools.database.load_string(text, database_format="dbc", strict=True)
    folder = _vehicle(tmp_path, text)
    rc, out = _check(capsys, folder)
    assert rc == 0, out
    assert "OK: the map is consistent with its DBC(s)." in out
    warnings = [line for line in out.splitlines() if line.startswith("warning: ")]
    assert len(warnings) == 2  # can0 and can1 both name the file
    assert all("strict=False" in w and "in message ESP12" in w and "EXTRA" in w for w in warnings)
    assert {re.match(r"warning: bus '(\w+)'", w).group(1) for w in warnings} == {"can0", "can1"}
    # the cantools database the simulator and encoders use is the same lenient load
    db = load_vehicle(folder).databases()["can0"]
    assert "EXTRA" in [s.name for s in db.get_message_by_name("ESP12").signals]


def test_map_reading_an_overlapping_signal_fails_naming_channel_signal_and_message(tmp_path, capsys) -> None:
    # EXTRA shares bits 40..43 with YAW_RATE, which the map reads as channel yaw_rate
    folder = _vehicle(tmp_path, _with_signal(' SG_ EXTRA : 40|4@1+ (1,0) [0|15] "" OSCC_HOST\n'))
    rc, out = _check(capsys, folder)
    assert rc == 2, out
    problems = [line for line in out.splitlines() if re.match(r"\s+\d+\. ", line)]
    assert len(problems) == 1, out
    p = problems[0]
    assert "channel 'yaw_rate'" in p and "signal YAW_RATE" in p and "message ESP12" in p and "EXTRA" in p
    assert any(line.startswith("warning: ") and "strict=False" in line for line in out.splitlines())


def test_every_overlap_is_found_not_only_the_first_cantools_names(tmp_path) -> None:
    # cantools' strict error names one pair; LONG_ACCEL (mapped) overlaps the second signal added
    text = _with_signal(' SG_ EXTRA : 11|2@1+ (1,0) [0|3] "" OSCC_HOST\n'
                        ' SG_ EXTRA2 : 20|2@1+ (1,0) [0|3] "" OSCC_HOST\n')
    folder = _vehicle(tmp_path, text)
    warnings: list[str] = []
    problems = check_vehicle(load_vehicle(folder), warnings)
    assert len(problems) == 1 and "channel 'accel_lon'" in problems[0] and "EXTRA2" in problems[0]
    assert "EXTRA2" not in " ".join(warnings)  # cantools' message names the first pair only


def test_signals_of_different_multiplexer_branches_may_share_bits(tmp_path) -> None:
    # MUXED (bits 11..12, in place of LAT_ACCEL_STAT/DIAG) selects YAW_RATE (m0) or OTHER (m1) on bits 40..
    text = _with_signal(' SG_ MUXED M : 11|2@1+ (1,0) [0|3] "" OSCC_HOST\n') \
        .replace(" SG_ YAW_RATE : 40|13@1+", " SG_ YAW_RATE m0 : 40|13@1+") \
        .replace(ESP12_LAST, ESP12_LAST + ' SG_ OTHER m1 : 40|8@1+ (1,0) [0|255] "" OSCC_HOST\n')
    text = "\n".join(line for line in text.split("\n") if "LAT_ACCEL_STAT :" not in line and
                     "LAT_ACCEL_DIAG :" not in line)
    text = re.sub(r"CM_ SG_ 544 LAT_ACCEL_(STAT|DIAG) [^;]*;\n", "", text)
    cantools.database.load_string(text, database_format="dbc", strict=True)  # strictly valid: the premise
    folder = _vehicle(tmp_path, text)
    warnings: list[str] = []
    assert check_vehicle(load_vehicle(folder), warnings) == [] and warnings == []


def test_map_over_a_dbc_in_opendbc_dialect_passes_with_the_dialect_warnings(tmp_path, capsys) -> None:
    text = KIA_DBC.read_text(encoding="utf-8")
    dialect = text.replace("(0.01,", "(.01,").replace('CM_ BO_ 544 "', 'CM_ SG_ 544 "')
    assert dialect.count("(.01,") >= 4 and 'CM_ SG_ 544 "' in dialect
    folder = _vehicle(tmp_path, dialect)
    rc, out = _check(capsys, folder)
    assert rc == 0, out
    warnings = [line for line in out.splitlines() if line.startswith("warning: ")]
    assert any("DBC dialect: number written without its leading zero" in w for w in warnings)
    assert any("DBC dialect: message comment written CM_ SG_ <id>" in w for w in warnings)
    # the same messages and signals as the shipped DBC
    ours, ref = load_vehicle(folder).databases()["can0"], cantools.database.load_file(KIA_DBC)
    assert [(m.name, [(s.name, s.scale, s.offset) for s in m.signals]) for m in ours.messages] == \
        [(m.name, [(s.name, s.scale, s.offset) for s in m.signals]) for m in ref.messages]


def test_shipped_map_loads_without_warnings(capsys) -> None:
    rc, out = _check(capsys, KIA_DIR)
    assert rc == 0 and "warning:" not in out
    warnings: list[str] = []
    assert check_vehicle(load_vehicle(KIA_DIR), warnings) == [] and warnings == []


def test_a_dbc_no_policy_can_load_is_one_problem_per_bus(tmp_path, capsys) -> None:
    folder = _vehicle(tmp_path, "BO_ this is not a dbc {{{\n")
    rc, out = _check(capsys, folder)
    assert rc == 2
    assert re.search(r"1\. bus 'can0': DBC file '.*kia_soul_ev\.dbc' cannot be parsed by cantools", out), out
    assert "strict)" not in out
