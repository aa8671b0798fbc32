"""The simulator's CAN encoder and candump -L writer (pipeline/sim/can_encode.py).

Independent truths: cantools' `Message.encode(scaling=True, strict=True)` for every frame's bytes and
`Message.decode` for the round trip; counters and checksums recomputed per frame in plain Python the way
openpilot/panda do; python-can's `CanutilsLogReader` reads the written log and python-can's
`CanutilsLogWriter` produces the reference lines.
"""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path

import can
import cantools
import numpy as np
import polars as pl
import pytest

from pipeline.dbc.rules import CHECKSUMS, message_bus, message_roles
from pipeline.frames.schema import FRAMES_SCHEMA, conform
from pipeline.sim.can_encode import (
    EncodeError,
    clip_to_signal_ranges,
    concat_frames,
    encode_frames,
    encode_messages,
    encode_payloads,
    format_candump,
    write_candump_log,
)

ROOT = Path(__file__).resolve().parents[1]
DBC_PATH = ROOT / "dbc" / "kia_soul_ev" / "kia_soul_ev.dbc"
T0 = 1_600_000_000_000_000_000  # 2020-09-13 UTC, in ns


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(DBC_PATH, strict=True)


def _random_values(message, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    roles = message_roles(message)
    skip = set(roles.constants) | {roles.counter, roles.checksum}
    out = {}
    for s in message.signals:
        if s.name in skip:
            continue
        lo = s.minimum if s.minimum is not None else 0.0
        hi = s.maximum if s.maximum is not None else 1.0
        out[s.name] = rng.uniform(lo, hi, n)
    return out


def _reference_frame(message, values: dict[str, float], index: int, counter_start: int = 0) -> bytes:
    """One frame the way openpilot builds it: cantools encode, then checksum of the bytes in plain Python."""
    roles = message_roles(message)
    v = dict(values)
    v.update(roles.constants)
    if roles.counter:
        sig = message.get_signal_by_name(roles.counter)
        v[roles.counter] = (counter_start + index) % (int(sig.maximum) + 1)
    if roles.checksum:
        v[roles.checksum] = 0
        data = message.encode(v, scaling=True, strict=True)
        if roles.checksum_algorithm == "sum8":
            v[roles.checksum] = sum(data) % 256
        else:  # hyundai_nibble_sum, as panda's hyundai_compute_checksum
            nibbles = sum((b & 0x0F) + (b >> 4) for b in data)
            v[roles.checksum] = (16 - nibbles % 16) % 16
    return message.encode(v, scaling=True, strict=True)


# ---------------------------------------------------------------------------------------------------
# bytes equal cantools
# ---------------------------------------------------------------------------------------------------


def test_every_kia_message_matches_cantools_and_round_trips(db):
    rng = np.random.default_rng(7)
    n = 150
    for message in db.messages:
        vals = _random_values(message, n, rng)
        t = T0 + np.arange(n, dtype=np.int64) * 10_000_000
        frames = encode_frames(message, vals, t, counter_start=3)
        data = frames["data"].to_list()
        for i in range(n):
            row = {k: float(a[i]) for k, a in vals.items()}
            assert data[i] == _reference_frame(message, row, i, counter_start=3), (message.name, i)
            decoded = message.decode(data[i], decode_choices=False)
            for name, value in row.items():
                sig = message.get_signal_by_name(name)
                if sig.is_float:
                    assert decoded[name] == pytest.approx(value, rel=1e-6, abs=1e-7)
                else:
                    assert abs(decoded[name] - value) <= abs(sig.scale) / 2 + 1e-9, (message.name, name)


def test_rounding_ties_follow_cantools(db):
    # exact half-way raw values: round-half-to-even like Python's round() in cantools
    cases = {
        "SAS11": ("SAS_Speed", [2.0, 6.0, 10.0, 14.0, 1018.0]),  # scale 4 -> raw .5 ties
        "E_EMS11": ("Accel_Pedal_Pos", [0.5, 1.5, 2.5, 3.5, 253.5]),  # identity conversion
        "WHEEL_SPEEDS": ("WHEEL_SPEED_FL", [0.015625, 0.046875, 0.078125, 100.015625]),  # 1/32 scale
        "MDPS12": ("CR_Mdps_StrColTq", [-7.99609375, -0.00390625, 0.00390625, 7.98828125]),  # 1/128, -8
    }
    for name, (signal, ties) in cases.items():
        m = db.get_message_by_name(name)
        n = len(ties)
        base = {
            s.name: np.full(n, s.minimum if s.minimum is not None else 0.0)
            for s in m.signals
            if s.name not in {message_roles(m).counter, message_roles(m).checksum}
        }
        base[signal] = np.array(ties)
        got = encode_frames(m, base, T0 + np.arange(n)).get_column("data").to_list()
        for i in range(n):
            assert got[i] == _reference_frame(m, {k: float(v[i]) for k, v in base.items()}, i)


SYNTHETIC_DBC = ("""VERSION ""
NS_ :
BS_:
BU_: A
BO_ 256 MOTO: 8 A
 SG_ M12 : 7|12@0- (0.5,-3) [-1027|1020.5] "" A
 SG_ M3 : 11|3@0+ (1,0) [0|7] "" A
 SG_ M20 : 23|20@0- (0.001,0) [-524.288|524.287] "" A
 SG_ L5 : 43|5@1+ (1,0) [0|31] "" A
 SG_ M1 : 56|1@0+ (1,0) [0|1] "" A
 SG_ M7 : 63|7@0+ (1,0) [0|127] "" A
BO_ 2566914048 FDX: 64 A
 SG_ D64 : 0|64@1- (1,0) [-1e300|1e300] "" A
 SG_ B40 : 71|40@0+ (1,0) [0|1099511627775] "" A
 SG_ L33 : 300|33@1- (0.25,10) [-1073741814|1073741833.75] "" A
 SG_ TAIL : 504|8@1+ (1,0) [0|255] "" A
BO_ 513 SHORT: 3 A
 SG_ BE16 : 7|16@0- (1,0) [-32768|32767] "" A
 SG_ LE8 : 16|8@1+ (1,0) [0|255] "" A
BA_DEF_ BO_ "VFrameFormat" ENUM """
                 '"StandardCAN","ExtendedCAN","reserved","reserved","reserved","reserved","reserved",'
                 '"reserved","reserved","reserved","reserved","reserved","reserved","reserved",'
                 '"StandardCAN_FD","ExtendedCAN_FD";\n'
                 """BA_DEF_DEF_ "VFrameFormat" "StandardCAN";
BA_ "VFrameFormat" BO_ 2566914048 15;
SIG_VALTYPE_ 2566914048 D64 : 2;
""")


def test_big_endian_signed_float64_and_fd_match_cantools(tmp_path):
    path = tmp_path / "synthetic.dbc"
    path.write_text(SYNTHETIC_DBC)
    sdb = cantools.database.load_file(path, strict=True)
    fdx = sdb.get_message_by_name("FDX")
    assert fdx.is_fd and fdx.is_extended_frame and fdx.length == 64
    rng = np.random.default_rng(11)
    n = 200
    for message in sdb.messages:
        vals = {}
        for s in message.signals:
            if s.is_float:
                vals[s.name] = rng.normal(0, 1e6, n)
            elif s.is_signed:
                vals[s.name] = rng.uniform(s.minimum, s.maximum, n)
            else:
                vals[s.name] = np.floor(rng.uniform(s.minimum, s.maximum, n))
        frames = encode_frames(message, vals, T0 + np.arange(n), bus="can9")
        assert frames["extended"].all() == message.is_extended_frame
        assert frames["fd"].all() == message.is_fd and (frames["dlc"] == message.length).all()
        for i, got in enumerate(frames["data"].to_list()):
            ref = message.encode({k: float(v[i]) for k, v in vals.items()}, scaling=True, strict=True)
            assert got == ref, (message.name, i)


# ---------------------------------------------------------------------------------------------------
# counters, checksums, magic bytes, frames contract
# ---------------------------------------------------------------------------------------------------


def test_counters_wrap_and_checksums_validate(db):
    n = 300
    t = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    sas = db.get_message_by_name("SAS11")
    frames = encode_frames(sas, {"SAS_Angle": np.linspace(-500, 500, n), "SAS_Speed": 0.0, "SAS_Stat": 0}, t)
    data = frames["data"].to_list()
    counts = [sas.decode(d)["MsgCount"] for d in data]
    assert counts == [i % 16 for i in range(n)]
    assert all(sum((b & 15) + (b >> 4) for b in d) % 16 == 0 for d in data)  # complete frame sums to 0 mod 16

    mdps = db.get_message_by_name("MDPS12")
    vals = {s.name: 0.0 for s in mdps.signals if s.name not in ("CF_Mdps_MsgCount2", "CF_Mdps_Chksum2")}
    vals["CR_Mdps_StrColTq"] = np.linspace(-7, 7, n)
    data = encode_frames(mdps, vals, t, counter_start=250)["data"].to_list()
    assert [d[2] for d in data] == [(250 + i) % 256 for i in range(n)]
    assert all(d[3] == (sum(d) - d[3]) % 256 for d in data)  # openpilot: checksum = sum(bytes, chk=0) % 256

    esp = db.get_message_by_name("ESP12")
    vals = {s.name: 0.0 for s in esp.signals if s.name not in ("ESP12_AliveCounter", "ESP12_Checksum")}
    data = encode_frames(esp, vals, t[:20])["data"].to_list()
    assert [d[7] & 0x0F for d in data] == [i % 16 for i in range(20)]
    assert all(sum((b & 15) + (b >> 4) for b in d) % 16 == 0 for d in data)


def test_checksum_functions_against_plain_python():
    rng = np.random.default_rng(3)
    payload = rng.integers(0, 256, (500, 8), dtype=np.uint8)
    nib = CHECKSUMS["hyundai_nibble_sum"][0](payload)
    s8 = CHECKSUMS["sum8"][0](payload)
    for i, row in enumerate(payload.tolist()):
        assert nib[i] == (16 - sum((b & 15) + (b >> 4) for b in row) % 16) % 16
        assert s8[i] == sum(row) % 256


def test_oscc_frames_start_with_magic_and_carry_float32(db):
    n = 50
    t = T0 + np.arange(n, dtype=np.int64) * 20_000_000
    for name in ("BRAKE_ENABLE", "STEERING_DISABLE", "THROTTLE_REPORT", "FAULT_REPORT"):
        m = db.get_message_by_name(name)
        vals = {s.name: 0.0 for s in m.signals if s.name not in message_roles(m).constants}
        frames = encode_frames(m, vals, t)
        assert all(d[:2] == b"\x05\xcc" for d in frames["data"].to_list())
        assert (frames["bus"] == "can1").all()
    cmd = db.get_message_by_name("STEERING_COMMAND")
    req = np.linspace(-1.0, 1.0, n)
    data = encode_frames(cmd, {"steering_command_torque_request": req}, t)["data"].to_list()
    for d, r in zip(data, req, strict=True):
        assert d[:2] == b"\x05\xcc" and d[6:] == b"\x00\x00"
        assert np.frombuffer(d[2:6], dtype="<f4")[0] == np.float32(r)


def test_frames_table_contract_and_bus_attribute(db):
    ws = db.get_message_by_name("WHEEL_SPEEDS")
    assert message_bus(ws) == "can0" and message_bus(db.get_message_by_name("BRAKE_COMMAND")) == "can1"
    vals = {s.name: np.full(4, 36.0) for s in ws.signals}
    frames = encode_frames(ws, vals, T0 + np.arange(4) * 20_000_000)
    assert dict(frames.schema) == FRAMES_SCHEMA
    assert frames.equals(conform(frames))
    assert frames["id"].to_list() == [0x4B0] * 4 and (frames["bus"] == "can0").all()
    assert frames["data"][0] == bytes.fromhex("8004800480048004")  # 36 km/h * 32 = 1152 = 0x480
    empty = encode_frames(ws, {s.name: np.zeros(0) for s in ws.signals}, np.zeros(0, dtype=np.int64))
    assert empty.height == 0 and dict(empty.schema) == FRAMES_SCHEMA


def test_encode_messages_merges_stably_by_time(db):
    sas, ws = db.get_message_by_name("SAS11"), db.get_message_by_name("WHEEL_SPEEDS")
    t_sas = T0 + np.arange(10, dtype=np.int64) * 10_000_000
    t_ws = T0 + np.arange(5, dtype=np.int64) * 20_000_000
    frames = encode_messages(
        db,
        {
            "SAS11": ({"SAS_Angle": 1.0, "SAS_Speed": 0.0, "SAS_Stat": 0}, t_sas),
            "WHEEL_SPEEDS": ({s.name: 10.0 for s in ws.signals}, t_ws),
        },
    )
    assert frames.height == 15 and frames["t_ns"].is_sorted()
    first = frames.filter(pl.col("t_ns") == T0)["id"].to_list()
    assert first == [sas.frame_id, ws.frame_id]  # ties keep the order of the streams
    assert concat_frames([]).height == 0


# ---------------------------------------------------------------------------------------------------
# errors and clipping
# ---------------------------------------------------------------------------------------------------


def test_errors_name_signal_and_row(db):
    sas = db.get_message_by_name("SAS11")
    t = T0 + np.arange(3)
    good = {"SAS_Angle": np.zeros(3), "SAS_Speed": 0.0, "SAS_Stat": 0}
    with pytest.raises(EncodeError, match="no values for signal\\(s\\) SAS_Stat"):
        encode_frames(sas, {"SAS_Angle": np.zeros(3), "SAS_Speed": 0.0}, t)
    with pytest.raises(EncodeError, match="'SAS_Angel'.*did you mean 'SAS_Angle'"):
        encode_frames(sas, {**good, "SAS_Angel": 1.0}, t)
    with pytest.raises(EncodeError, match="SAS_Angle: row 2 value 4000.0 outside the DBC range"):
        encode_frames(sas, {**good, "SAS_Angle": np.array([0.0, 1.0, 4000.0])}, t)
    with pytest.raises(EncodeError, match="SAS_Angle: row 1 is nan"):
        encode_frames(sas, {**good, "SAS_Angle": np.array([0.0, math.nan, 1.0])}, t)
    with pytest.raises(EncodeError, match="t_ns decreases at row 2"):
        encode_frames(sas, good, np.array([T0, T0 + 5, T0 + 1]))
    with pytest.raises(EncodeError, match="2 values for 3 frames"):
        encode_frames(sas, {**good, "SAS_Angle": np.zeros(2)}, t)
    with pytest.raises(EncodeError, match="expected numbers"):
        encode_frames(sas, {**good, "SAS_Stat": np.array(["ok"] * 3)}, t)
    cmd = db.get_message_by_name("BRAKE_COMMAND")
    with pytest.raises(EncodeError, match="row 0 value 1.5 outside"):
        encode_payloads(cmd, {"brake_command_pedal_request": np.array([1.5])}, 1)


def test_clip_to_signal_ranges_counts_and_then_encodes(db):
    sas = db.get_message_by_name("SAS11")
    angle = np.array([-5000.0, -10.0, 0.0, 3276.7, 9999.0, math.nan])
    clipped, counts = clip_to_signal_ranges(sas, {"SAS_Angle": angle, "SAS_Speed": np.full(6, 2000.0)})
    assert counts == {"SAS_Angle": 2, "SAS_Speed": 6}
    np.testing.assert_array_equal(clipped["SAS_Angle"][:5], [-3276.8, -10.0, 0.0, 3276.7, 3276.7])
    ok = {k: v[:5] for k, v in clipped.items()}
    frames = encode_frames(sas, {**ok, "SAS_Stat": 0}, T0 + np.arange(5))
    dec = [sas.decode(d)["SAS_Angle"] for d in frames["data"].to_list()]
    assert dec == pytest.approx([-3276.8, -10.0, 0.0, 3276.7, 3276.7])


# ---------------------------------------------------------------------------------------------------
# candump -L writer
# ---------------------------------------------------------------------------------------------------


def _mixed_frames(db, tmp_path) -> pl.DataFrame:
    """OBD + OSCC frames of the KIA DBC plus extended and FD frames, with ns-resolution timestamps."""
    rng = np.random.default_rng(5)
    tables = []
    for name, period in (("SAS11", 10_000_123), ("WHEEL_SPEEDS", 20_000_077),
                         ("STEERING_COMMAND", 20_000_000)):
        m = db.get_message_by_name(name)
        n = 40
        t = T0 + 999 + np.arange(n, dtype=np.int64) * period
        tables.append(encode_frames(m, _random_values(m, n, rng), t))
    path = tmp_path / "synthetic.dbc"
    path.write_text(SYNTHETIC_DBC)
    sdb = cantools.database.load_file(path, strict=True)
    fdx = sdb.get_message_by_name("FDX")
    vals = {"D64": rng.normal(0, 1, 7), "B40": np.arange(7.0), "L33": np.zeros(7), "TAIL": np.arange(7.0)}
    tables.append(encode_frames(fdx, vals, T0 + 1_000_000 * np.arange(7, dtype=np.int64), bus="can2"))
    return concat_frames(tables)


def test_candump_log_reads_back_with_python_can(db, tmp_path):
    frames = _mixed_frames(db, tmp_path)
    out = tmp_path / "drive.log"
    assert write_candump_log(frames, out) == frames.height
    msgs = list(can.CanutilsLogReader(out))
    assert len(msgs) == frames.height
    rows = frames.to_dicts()
    for msg, row in zip(msgs, rows, strict=True):
        assert msg.arbitration_id == row["id"]
        assert msg.is_extended_id == row["extended"] and msg.is_fd == row["fd"]
        assert bytes(msg.data) == row["data"] and msg.dlc == row["dlc"]
        assert msg.channel == row["bus"]
        assert round(msg.timestamp * 1e6) == row["t_ns"] // 1000  # exact microseconds (floor of ns)
    text = out.read_text()
    assert text.endswith("\n") and text.count("\n") == frames.height
    assert " 2B0#" in text and " 19000000##0" in text  # 3-digit standard, 8-digit extended, FD flags
    assert text == text.upper().replace("CAN", "can")  # hex is uppercase


def test_candump_lines_equal_python_can_writer(db, tmp_path):
    frames = _mixed_frames(db, tmp_path).with_columns((pl.col("t_ns") // 1000) * 1000)  # whole microseconds
    ref = tmp_path / "ref.log"
    with can.CanutilsLogWriter(ref) as writer:
        for row in frames.to_dicts():
            writer.on_message_received(
                can.Message(
                    timestamp=row["t_ns"] / 1e9,
                    arbitration_id=row["id"],
                    is_extended_id=row["extended"],
                    is_fd=row["fd"],
                    data=row["data"],
                    channel=row["bus"],
                )
            )
    expected = [line.removesuffix(" R") for line in ref.read_text().splitlines()]
    assert format_candump(frames).decode().splitlines() == expected


def test_write_is_sorted_atomic_and_validates(db, tmp_path):
    frames = _mixed_frames(db, tmp_path)
    shuffled = frames.sample(fraction=1.0, shuffle=True, seed=1)
    out = tmp_path / "drive.log"
    write_candump_log(shuffled, out)
    times = [m.timestamp for m in can.CanutilsLogReader(out)]
    assert times == sorted(times)
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o644
    before = out.read_bytes()
    bad = frames.filter(~pl.col("extended"))
    bad = bad.with_columns(
        pl.when(pl.int_range(pl.len()) == 3).then(0x800).otherwise(pl.col("id")).alias("id"))
    bad = bad.with_columns(pl.col("id").cast(pl.UInt32))
    with pytest.raises(ValueError, match="frame 3: id 0x800 does not fit a 11-bit identifier"):
        write_candump_log(bad, out)
    assert out.read_bytes() == before  # the old log is intact
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []
    with pytest.raises(ValueError, match="9 data bytes is not a valid CAN payload"):
        write_candump_log(frames.head(1).with_columns(pl.lit(b"\x00" * 9).alias("data"),
                                                      pl.lit(False).alias("fd")), out)
    with pytest.raises(ValueError, match="whitespace"):
        write_candump_log(frames.head(2).with_columns(pl.lit("can 0").alias("bus")), out)
    write_candump_log(frames.head(0), tmp_path / "empty.log")
    assert (tmp_path / "empty.log").read_bytes() == b""


def test_writer_is_deterministic_and_chunking_invisible(db, tmp_path, monkeypatch):
    import pipeline.sim.can_encode as ce

    frames = _mixed_frames(db, tmp_path)
    a, b, c = tmp_path / "a.log", tmp_path / "b.log", tmp_path / "c.log"
    write_candump_log(frames, a)
    write_candump_log(frames, b)
    assert a.read_bytes() == b.read_bytes()
    monkeypatch.setattr(ce, "_WRITE_CHUNK_ROWS", 7)  # chunks start mid-table: sliced Arrow buffers
    write_candump_log(frames, c)
    assert c.read_bytes() == a.read_bytes()
    bad = frames.with_columns(
        pl.when(pl.int_range(pl.len()) == 30).then(-5).otherwise(pl.col("t_ns")).alias("t_ns"))
    with pytest.raises(ValueError, match="frame 0: t_ns -5 is before 1970"):
        write_candump_log(bad, c)  # sorted first, so the negative time is frame 0
    std = frames.filter(~pl.col("extended"))
    bad = std.with_columns(
        pl.when(pl.int_range(pl.len()) == 30).then(0x900).otherwise(pl.col("id")).alias("id"))
    with pytest.raises(ValueError, match="frame 30: id 0x900"):
        write_candump_log(bad.with_columns(pl.col("id").cast(pl.UInt32)), c)  # row counted across chunks


def test_si_round_trip_through_vehicle_map(db):
    """Simulator path: SI channel values -> Channel.from_si -> encode -> cantools decode -> Channel.to_si."""
    from pipeline.vehicle.signal_map import load_vehicle

    veh = load_vehicle(ROOT / "dbc" / "kia_soul_ev" / "vehicle.yaml")
    rng = np.random.default_rng(9)
    n = 100
    t = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    for (_bus, msg_name), channels in veh.channels_by_message().items():
        m = db.get_message_by_name(msg_name)
        si = {ch.signal: rng.uniform(*ch.range, n) for ch in channels}
        values = {s.name: 0.0 for s in m.signals if s.name not in message_roles(m).constants}
        values.pop(message_roles(m).counter, None)
        values.pop(message_roles(m).checksum, None)
        for ch in channels:
            values[ch.signal] = ch.from_si(si[ch.signal])
        values, _ = clip_to_signal_ranges(m, values)
        frames = encode_frames(m, values, t)
        for i, data in enumerate(frames["data"].to_list()):
            dec = m.decode(data, decode_choices=False)
            for ch in channels:
                sig = m.get_signal_by_name(ch.signal)
                quantum = abs(sig.scale * ch.scale)
                expected = ch.to_si(values[ch.signal][i])
                assert abs(ch.to_si(dec[ch.signal]) - expected) <= quantum / 2 + 1e-9, (ch.name, i)
