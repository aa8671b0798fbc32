"""Warnings where a DBC and a log do not fit: `decode_files.fit_warnings`, through decode_files and the CLI.

Three misfits must be named, each exactly when it happens: a DBC that matches no ID of the log (the wrong
car's DBC), a DBC given for a bus the log does not have (`can2=...`, or a log recorded on `vcan0`), and a
message whose DLC differs from the DBC's length in most (> 50 %) of its frames. The repo's KIA DBC against
a log it fits (with a few odd frames and unknown ids, as real logs have) gives none. Logs are written by
python-can's CanutilsLogWriter, DBCs by cantools.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import can
import cantools
import pytest
from cantools.database.can import Database, Message, Signal

from pipeline.cli import main
from pipeline.dbc import BusDbcs, LoadedDbc, load_dbcs
from pipeline.frames import candump
from pipeline.ingest.decode_files import FrameCounts, decode_files, fit_warnings, read_inputs
from pipeline.ingest.inspect import dbc_fit_warnings

KIA = "dbc/kia_soul_ev/kia_soul_ev.dbc"
T0 = 1_700_000_000.0


def _kia_layout() -> dict[str, list[tuple[int, int]]]:
    """Bus -> [(frame id, DBC length)] of the KIA DBC's messages, on the bus its N2cBus attribute names."""
    db = cantools.database.load_file(KIA)
    out: dict[str, list[tuple[int, int]]] = {}
    for m in db.messages:
        out.setdefault(m.dbc.attributes["N2cBus"].value, []).append((m.frame_id, m.length))
    return out


def _write_log(
    path: Path, frames: list[tuple[str, int, int]], *, seed: int = 1, extended: bool = False
) -> Path:
    """A candump -L log of (bus, id, payload length) frames, in this order, 1 ms apart."""
    rng = random.Random(seed)
    with can.CanutilsLogWriter(str(path)) as w:
        for k, (bus, fid, n) in enumerate(frames):
            w.on_message_received(can.Message(
                timestamp=T0 + k * 1e-3, channel=bus, arbitration_id=fid,
                is_extended_id=extended or fid > 0x7FF, data=bytes(rng.randrange(256) for _ in range(n)),
            ))
    return path


def _fitting_frames(repeat: int = 20, *, bus_of=lambda b: b) -> list[tuple[str, int, int]]:
    """Every KIA message on its bus with the DBC's length, `repeat` times round; plus odd frames that stay
    below the warning threshold: ESP12 short in 1 of 20, SAS11 long in 10 of 20 (exactly half), and
    two ids no DBC knows."""
    layout = _kia_layout()
    out = []
    for r in range(repeat):
        for bus, msgs in layout.items():
            for fid, length in msgs:
                n = length
                if fid == 0x220 and r == 0:
                    n = 6
                if fid == 0x2B0 and r % 2:
                    n = 8
                out.append((bus_of(bus), fid, n))
        out.append((bus_of("can0"), 0x7DF, 8))
        out.append((bus_of("can1"), 0x555, 3))
    return out


def _other_car_dbc(path: Path) -> Path:
    msgs = [Message(0x500, "OTHER_A", 8, [Signal("a", 0, 16)]),
            Message(0x501, "OTHER_B", 4, [Signal("b", 0, 8)])]
    path.write_text(Database(msgs).as_dbc_string())
    return path


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _warning_lines(text: str) -> list[str]:
    return [ln[len("warning: "):] for ln in text.splitlines() if ln.startswith("warning: ")]


# -------------------------------------------------------------------------------------------- a log that fits


def test_kia_dbc_on_a_log_it_fits_gives_no_warning(tmp_path, capsys):
    log = _write_log(tmp_path / "can.log", _fitting_frames())
    specs = [f"can0={KIA}", f"can1={KIA}"]
    dbcs = load_dbcs(specs)
    out = decode_files([log], dbcs, tmp_path / "out")
    assert out.warnings == []
    assert out.summary["warnings"] == []
    # the odd frames are there (counted), just not a majority of any message
    assert out.summary["short_frames"] == 1 and out.summary["dlc_mismatch_frames"] == 10
    assert out.summary["unknown_ids"] == 2
    frames, _ = read_inputs([log])
    assert dbc_fit_warnings(frames, dbcs, source=str(log)) == []
    assert dbc_fit_warnings(frames, load_dbcs([KIA]), source=str(log)) == []  # one DBC for every bus

    rc, stdout, stderr = _cli(capsys, "decode", "--dbc", specs[0], "--dbc", specs[1], str(log),
                              "--out", str(tmp_path / "cli"), "--quiet")
    assert rc == 0 and "warning" not in stderr, stderr
    rc, stdout, stderr = _cli(capsys, "inspect", str(log), "--dbc", specs[0], "--dbc", specs[1])
    assert rc == 0 and "warning" not in stdout + stderr and "ESP12" in stdout


# ---------------------------------------------------------------------------------------------- the misfits


def test_dbc_matching_no_id_of_the_log(tmp_path, capsys):
    log = _write_log(tmp_path / "can.log", _fitting_frames(3))
    other = _other_car_dbc(tmp_path / "other_car.dbc")
    n_can0 = len(_kia_layout()["can0"]) + 1  # its messages and 0x7DF
    n_all = n_can0 + len(_kia_layout()["can1"]) + 1

    dbcs = load_dbcs([str(other)])
    out = decode_files([log], dbcs, tmp_path / "out")
    want = f"{other} matches none of the {n_all} IDs in {log} (buses can0, can1): wrong DBC for this log?"
    assert out.warnings == [want]
    assert out.summary["warnings"] == [want] and out.summary["decoded"] == 0

    # for one bus: only that bus's IDs count; the KIA DBC on can1 fits, so it gets no warning
    dbcs = load_dbcs([f"can0={other}", f"can1={KIA}"])
    want0 = f"{other} matches none of the {n_can0} IDs in {log} (bus can0): wrong DBC for this log?"
    assert decode_files([log], dbcs, tmp_path / "out2").warnings == [want0]

    # a DBC that matches one ID is not "wrong"
    one = _write_log(tmp_path / "one.log", [("can0", 0x100, 8), ("can0", 0x501, 4)])
    assert decode_files([one], load_dbcs([str(other)]), tmp_path / "out3").warnings == []
    lone = _write_log(tmp_path / "lone.log", [("can0", 0x100, 8)] * 3)
    assert decode_files([lone], load_dbcs([str(other)]), tmp_path / "out4").warnings == [
        f"{other} does not match the one ID in {lone} (bus can0): wrong DBC for this log?"]

    rc, _, stderr = _cli(capsys, "decode", "--dbc", str(other), str(log), "--out", str(tmp_path / "cli"),
                         "--quiet")
    assert rc == 0 and _warning_lines(stderr) == [want]
    rc, stdout, _ = _cli(capsys, "inspect", str(log), "--dbc", str(other))
    assert rc == 0 and _warning_lines(stdout) == [want]
    table_end = stdout.index("frames on 2 bus(es)")
    assert stdout.index(f"warning: {want}") > table_end  # below the table


def test_dbc_for_a_bus_the_log_does_not_have(tmp_path, capsys):
    log = _write_log(tmp_path / "can.log", _fitting_frames(3))
    specs = [f"can0={KIA}", f"can1={KIA}", f"can2={KIA}"]  # a typo'd third bus
    out = decode_files([log], load_dbcs(specs), tmp_path / "out")
    want = f"can2={KIA}: bus can2 is not in {log} (buses: can0, can1)"
    assert out.warnings == [want] and out.summary["warnings"] == [want]
    rc, _, stderr = _cli(capsys, "decode", *(f"--dbc={s}" for s in specs), str(log),
                         "--out", str(tmp_path / "c"), "--quiet")
    assert rc == 0 and _warning_lines(stderr) == [want]

    # the log was recorded on vcan0: both per-bus DBCs name buses it lacks, and nothing is decoded
    vlog = _write_log(tmp_path / "vcan.log", _fitting_frames(3, bus_of=lambda b: "vcan0"))
    out = decode_files([vlog], load_dbcs(specs[:2]), tmp_path / "vout")
    assert out.warnings == [f"can0={KIA}: bus can0 is not in {vlog} (bus: vcan0)",
                            f"can1={KIA}: bus can1 is not in {vlog} (bus: vcan0)"]
    assert out.summary["decoded"] == 0
    rc, stdout, _ = _cli(capsys, "inspect", str(vlog), "--dbc", specs[0], "--dbc", specs[1])
    assert rc == 0 and _warning_lines(stdout) == out.warnings


def test_dlc_differs_from_the_dbc_in_most_frames(tmp_path, capsys):
    # ESP12 (8 bytes in the DBC) sent with 6 bytes always, SAS11 (5 bytes) with 8 in 11 of 20 frames
    frames = [(b, fid, 6 if fid == 0x220 else n) for b, fid, n in _fitting_frames(20)]
    sas = 0
    for k, (b, fid, _) in enumerate(frames):
        if fid == 0x2B0:
            frames[k] = (b, fid, 8 if sas < 11 else 5)
            sas += 1
    log = _write_log(tmp_path / "can.log", frames)
    specs = [f"can0={KIA}", f"can1={KIA}"]
    out = decode_files([log], load_dbcs(specs), tmp_path / "out")
    want = ["ESP12 (0x220, can0): DLC 6 in 20 of 20 frames, DBC says 8; shorter frames are not decoded",
            "SAS11 (0x2B0, can0): DLC 8 in 11 of 20 frames, DBC says 5"]
    assert out.warnings == want
    assert out.summary["short_frames"] == 20 and out.summary["dlc_mismatch_frames"] == 11
    rc, _, stderr = _cli(capsys, "decode", "--dbc", specs[0], "--dbc", specs[1], str(log),
                         "--out", str(tmp_path / "c"), "--quiet")
    assert rc == 0 and _warning_lines(stderr) == want
    rc, stdout, _ = _cli(capsys, "inspect", str(log), "--dbc", specs[0], "--dbc", specs[1])
    assert rc == 0 and _warning_lines(stdout) == want


def test_dlc_threshold_is_a_strict_majority_per_message_and_bus():
    dbcs = load_dbcs([KIA])
    esp = ("can0", 0x220, False)
    # half the frames off: no warning; one more: warning; frame counts with thousands separators
    assert fit_warnings({(*esp, 8): 7_500, (*esp, 6): 7_500}, dbcs, source="x.log") == []
    assert fit_warnings({(*esp, 8): 7_499, (*esp, 6): 7_500, (*esp, 7): 1}, dbcs, source="x.log") == [
        "ESP12 (0x220, can0): DLC 6, 7 in 7,501 of 15,000 frames, DBC says 8; shorter frames are not decoded"]
    # per bus: the same message fits on can1 and not on can0
    assert fit_warnings({(*esp, 6): 3, ("can1", 0x220, False, 8): 30}, dbcs, source="x.log") == [
        "ESP12 (0x220, can0): DLC 6 in 3 of 3 frames, DBC says 8; shorter frames are not decoded"]
    # longer frames decode (from the first bytes): no note about shorter ones
    assert fit_warnings({(*esp, 12): 2}, dbcs, source="x.log") == [
        "ESP12 (0x220, can0): DLC 12 in 2 of 2 frames, DBC says 8"
    ]
    assert fit_warnings({}, dbcs, source="x.log") == []  # no frames: nothing to compare
    # an id above 0x7FF is extended, as the decoder reads it, even where a table's flag says otherwise
    other = Database([Message(0x18FEF100, "CCVS", 8, [Signal("speed", 8, 16)], is_extended_frame=True)])
    mem = BusDbcs({"*": (LoadedDbc.of(other, "<memory>", "0" * 64),)})
    assert fit_warnings({("can0", 0x18FEF100, False, 8): 5}, mem, source="x.log") == []
    assert fit_warnings({("can0", 0x18FEF100, False, 2): 5}, mem, source="x.log") == [
        "CCVS (0x18FEF100, can0): DLC 2 in 5 of 5 frames, DBC says 8; shorter frames are not decoded"]


def test_j1939_ids_match_by_pgn_only_with_j1939(tmp_path):
    dbc = tmp_path / "j1939.dbc"
    dbc.write_text(
        Database([Message(0x18FEF100, "CCVS", 8, [Signal("speed", 8, 16)], is_extended_frame=True)])
        .as_dbc_string()
    )
    log = _write_log(tmp_path / "truck.log", [("can0", 0x18FEF117, 8), ("can0", 0x18FEF121, 4)] * 5)
    dbcs = load_dbcs([str(dbc)])
    plain = decode_files([log], dbcs, tmp_path / "a")
    assert plain.warnings == [f"{dbc} matches none of the 2 IDs in {log} (bus can0): wrong DBC for this log?"]
    j = decode_files([log], dbcs, tmp_path / "b", j1939=True)
    assert j.warnings == []  # 5 of the 10 CCVS frames (both source addresses) are short: half, not most


# ---------------------------------------------------------------------------------------------- counting


def test_chunked_counts_equal_the_table_counts(tmp_path, monkeypatch):
    rng = random.Random(3)
    layout = _kia_layout()
    frames = []
    for _ in range(4000):
        bus = rng.choice(["can0", "can1"])
        fid, length = rng.choice(layout[bus])
        frames.append((bus, fid, length if rng.random() > 0.2 else rng.randrange(9)))
    frames += [("can0", 0x220, 3)] * 900 + [("can2", 0x7DF, 8)] * 5  # ESP12 mostly short; a bus no DBC names
    log = _write_log(tmp_path / "can.log", frames)
    specs = [f"can0={KIA}", f"can1={KIA}", f"vcan0={KIA}"]
    dbcs = load_dbcs(specs)

    table, _ = read_inputs([log])
    counts = FrameCounts()
    counts.add_frames(table)
    assert sum(counts.counts.values()) == len(frames)
    want = fit_warnings(counts, dbcs, source=str(log))
    assert want[0] == f"vcan0={KIA}: bus vcan0 is not in {log} (buses: can0, can1, can2)"
    assert any(w.startswith("ESP12 (0x220, can0): DLC 3") for w in want)

    whole = decode_files([log], dbcs, tmp_path / "whole", chunk_frames=None)
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 2048)  # many text chunks
    chunked = decode_files([log], dbcs, tmp_path / "chunked", chunk_frames=300)
    assert whole.warnings == want and chunked.warnings == want
    assert chunked.summary == whole.summary


def test_decode_report_of_a_drive_carries_the_warnings(tmp_path):
    from pipeline.ingest.drive import DECODE_REPORT, decode_drive
    from pipeline.vehicle.signal_map import load_vehicle

    raw = tmp_path / "drive"
    raw.mkdir()
    _write_log(raw / "can.log", _fitting_frames(3, bus_of=lambda b: "can0"))  # the control bus is missing
    report = decode_drive(raw, load_vehicle("dbc/kia_soul_ev"), tmp_path / "decoded")
    on_disk = json.loads((tmp_path / "decoded" / DECODE_REPORT).read_text())
    warnings = on_disk["decode"]["warnings"]
    assert warnings == report["decode"]["warnings"]
    assert len(warnings) == 1 and warnings[0].startswith("can1=") and warnings[0].endswith(
        f"kia_soul_ev.dbc: bus can1 is not in {raw / 'can.log'} (bus: can0)")


@pytest.mark.parametrize("bus_of", [lambda b: b, lambda b: "can0"])
def test_fitting_frames_give_no_warning_with_one_dbc_for_every_bus(tmp_path, bus_of):
    log = _write_log(tmp_path / "can.log", _fitting_frames(5, bus_of=bus_of))
    assert decode_files([log], load_dbcs([KIA]), tmp_path / "o").warnings == []
