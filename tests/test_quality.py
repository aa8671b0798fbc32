"""Data-quality report: injected faults in encoder-built frames are counted exactly; sections and files.

Truth is what the test injects (which frames it drops, which bytes it corrupts) and cantools' decode of
the same payloads; the quality module never sees either.
"""

from __future__ import annotations

import json
from pathlib import Path

import cantools
import numpy as np
import polars as pl
import pytest

from pipeline.dbc import decode_frames, load_dbcs
from pipeline.dbc.rules import field_bits, field_raw, message_roles
from pipeline.frames.schema import FRAMES_SCHEMA, ParseReport
from pipeline.quality import (
    can_quality,
    drive_quality,
    stale_s_from_vehicle,
    timeline_quality,
    video_quality,
    write_quality_report,
)
from pipeline.sim.can_encode import concat_frames, encode_frames
from pipeline.video.codec import VideoReport

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "kia_soul_ev" / "kia_soul_ev.dbc"
T0 = 1_700_000_000_000_000_000  # UTC epoch ns
MS = 1_000_000


@pytest.fixture(scope="module")
def db() -> cantools.database.Database:
    return cantools.database.load_file(str(DBC))


def _stream(db, name: str, n: int, period_ms: int, seed: int) -> pl.DataFrame:
    """n frames of one KIA message with random in-range data signals, counters/checksums/magic auto."""
    msg = db.get_message_by_name(name)
    roles = message_roles(msg)
    auto = {roles.counter, roles.checksum, *roles.constants}
    rng = np.random.default_rng(seed)
    values = {}
    for s in msg.signals:
        if s.name in auto:
            continue
        lo, hi = s.minimum, s.maximum
        v = rng.uniform(lo, hi, n)
        values[s.name] = (
            v if s.is_float else np.clip(np.round((v - s.offset) / s.scale) * s.scale + s.offset, lo, hi)
        )
    t = T0 + np.arange(n, dtype=np.int64) * period_ms * MS
    return encode_frames(msg, values, t)


def _corrupt(df: pl.DataFrame, rows: list[int], byte: int, xor: int) -> pl.DataFrame:
    data = df["data"].to_list()
    for r in rows:
        b = bytearray(data[r])
        b[byte] ^= xor
        data[r] = bytes(b)
    return df.with_columns(pl.Series("data", data, dtype=pl.Binary))


def _resize(df: pl.DataFrame, rows: list[int], length: int) -> pl.DataFrame:
    data = df["data"].to_list()
    for r in rows:
        data[r] = (data[r] + bytes(8))[:length]
    return df.with_columns(pl.Series("data", data, dtype=pl.Binary), pl.col("dlc"))


def _drop(df: pl.DataFrame, rows: list[int]) -> pl.DataFrame:
    keep = np.ones(df.height, dtype=bool)
    keep[rows] = False
    return df.filter(pl.Series(keep))


def _raw_frames(bus: str, fid: int, extended: bool, n: int, period_ms: int) -> pl.DataFrame:
    t = T0 + 3 * MS + np.arange(n, dtype=np.int64) * period_ms * MS
    return pl.DataFrame(
        {
            "t_ns": t,
            "bus": [bus] * n,
            "id": [fid] * n,
            "extended": [extended] * n,
            "fd": [False] * n,
            "dlc": [8] * n,
            "data": [bytes(range(8))] * n,
        },
        schema=FRAMES_SCHEMA,
    )


# what the faulty drive injects (frame indices refer to each clean stream)
SAS_DROPPED = [20, 57, 133]  # isolated: 3 counter jumps, 3 frames lost
ESP_BLOCK = list(range(100, 130))  # 30 consecutive behind a 4-bit counter: 1 jump, 30 lost, one 310 ms gap
MDPS_BAD_CHECKSUM = [5, 6, 90, 150]  # sum8, a sourced algorithm
SAS_BAD_CHECKSUM = [3, 170]  # hyundai_nibble_sum on SAS11: an ASSUMPTION in the DBC
SAS_LONG = [40, 41, 42]  # 8 bytes instead of 5
WHEEL_SHORT = [10, 11, 12, 60, 99]  # 4 bytes instead of 8
BRAKE_BAD_MAGIC = [0, 49, 77]


def _clean(db) -> dict[str, pl.DataFrame]:
    return {
        "SAS11": _stream(db, "SAS11", 200, 10, 1),
        "ESP12": _stream(db, "ESP12", 200, 10, 2),
        "MDPS12": _stream(db, "MDPS12", 200, 10, 3),
        "WHEEL_SPEEDS": _stream(db, "WHEEL_SPEEDS", 100, 20, 4),
        "E_EMS11": _stream(db, "E_EMS11", 200, 10, 5),
        "BRAKE_REPORT": _stream(db, "BRAKE_REPORT", 100, 20, 6),
    }


def _faulty(db) -> pl.DataFrame:
    s = _clean(db)
    sas = _resize(_corrupt(s["SAS11"], SAS_BAD_CHECKSUM, 4, 0x30), SAS_LONG, 8)
    parts = [
        _drop(sas, SAS_DROPPED),
        _drop(s["ESP12"], ESP_BLOCK),
        _corrupt(s["MDPS12"], MDPS_BAD_CHECKSUM, 3, 0x5A),
        _resize(s["WHEEL_SPEEDS"], WHEEL_SHORT, 4),
        s["E_EMS11"],
        _corrupt(s["BRAKE_REPORT"], BRAKE_BAD_MAGIC, 0, 0xFF),
        _raw_frames("can0", 0x123, False, 7, 100),
        _raw_frames("can1", 0x18FEF100, True, 2, 500),
    ]
    return concat_frames(parts).with_columns(pl.col("data").bin.size().cast(pl.UInt8).alias("dlc"))


def _parse_report(frames: int) -> ParseReport:
    rep = ParseReport(source="drive.log", frames=frames, remote=2, error_frames=1)
    rep.add_bad(
        [3, 17, 99],
        [
            "line 3: no timestamp: garbage",
            "line 17: bad id: (1.0) can0 XYZ#00",
            "line 99: odd hex: (2.0) can0 123#0",
        ],
    )
    rep.records = frames + rep.remote + rep.error_frames + rep.bad
    return rep


def _by_id(section: dict, bus: str, fid: int) -> dict:
    (row,) = [r for r in section["ids"] if r["bus"] == bus and r["id"] == fid]
    return row


@pytest.fixture(scope="module")
def faulty_section(db) -> dict:
    frames = _faulty(db)
    return can_quality(
        frames, _parse_report(frames.height), load_dbcs([str(DBC)]), stale_s_by_message={"ESP12": 0.1}
    )


def test_counter_jumps_equal_the_frames_dropped(faulty_section):
    sas = _by_id(faulty_section, "can0", 0x2B0)["counter"]
    assert (sas["jumps"], sas["frames_lost"], sas["repeats"]) == (len(SAS_DROPPED), len(SAS_DROPPED), 0)
    # the jump is seen on the frame after each dropped one
    assert sas["first_jumps_t_ns"] == [T0 + (i + 1) * 10 * MS for i in SAS_DROPPED]
    esp = _by_id(faulty_section, "can0", 0x220)
    assert (esp["counter"]["jumps"], esp["counter"]["frames_lost"]) == (1, len(ESP_BLOCK))  # 30, not 30 % 16
    assert esp["counter"]["modulus"] == 16
    assert _by_id(faulty_section, "can0", 0x251)["counter"]["jumps"] == 0  # MDPS12, 8-bit counter, intact
    t = faulty_section["totals"]
    assert t["counter_jumps"] == len(SAS_DROPPED) + 1
    assert t["frames_lost"] == len(SAS_DROPPED) + len(ESP_BLOCK)


def test_gaps_over_the_staleness_limit(faulty_section):
    esp = _by_id(faulty_section, "can0", 0x220)
    assert esp["stale_s"] == 0.1 and esp["gaps"] == 1
    assert esp["longest_gap_s"] == pytest.approx((len(ESP_BLOCK) + 1) * 0.010, abs=1e-12)
    assert esp["first_gaps_ns"] == [[T0 + 99 * 10 * MS, T0 + 130 * 10 * MS]]
    # SAS11's single drops (20 ms) stay under its default limit of 5 cycles (50 ms)
    sas = _by_id(faulty_section, "can0", 0x2B0)
    assert sas["stale_s"] == pytest.approx(0.05) and sas["gaps"] == 0
    assert faulty_section["totals"]["gaps"] == 1


def test_checksum_failures_verified_and_assumed_apart(faulty_section):
    mdps = _by_id(faulty_section, "can0", 0x251)["checksum"]
    assert (mdps["algorithm"], mdps["algorithm_assumed"], mdps["failures"]) == ("sum8", False, 4)
    assert mdps["checked"] == 200
    sas = _by_id(faulty_section, "can0", 0x2B0)["checksum"]
    assert (sas["algorithm"], sas["algorithm_assumed"], sas["failures"]) == ("hyundai_nibble_sum", True, 2)
    assert _by_id(faulty_section, "can0", 0x220)["checksum"]["failures"] == 0  # ESP12 intact
    t = faulty_section["totals"]
    assert (t["checksum_failures"], t["checksum_failures_unverified"]) == (
        len(MDPS_BAD_CHECKSUM),
        len(SAS_BAD_CHECKSUM),
    )
    assumed = {(a["message"], a["signal"]) for a in faulty_section["checksum_assumptions"]}
    assert assumed == {("SAS11", "CheckSum"), ("ESP12", "ESP12_Checksum")}


def test_magic_unknown_short_long_and_parse(faulty_section):
    brake = _by_id(faulty_section, "can1", 0x73)
    assert brake["magic"]["mismatches"] == len(BRAKE_BAD_MAGIC)
    assert brake["magic"]["signals"] == ["brake_report_magic"]
    assert _by_id(faulty_section, "can0", 0x4B0)["short"] == len(WHEEL_SHORT)
    assert _by_id(faulty_section, "can0", 0x2B0)["long"] == len(SAS_LONG)
    t = faulty_section["totals"]
    assert (t["short_frames"], t["dlc_mismatch_frames"], t["magic_mismatches"]) == (5, 3, 3)
    assert (t["unknown_ids"], t["unknown_id_frames"]) == (2, 9)
    assert {(u["bus"], u["id_hex"], u["frames"]) for u in faulty_section["unknown_ids"]} == {
        ("can0", "0x123", 7),
        ("can1", "0x18FEF100", 2),
    }
    assert _by_id(faulty_section, "can0", 0x123)["message"] is None
    assert (t["unparsable_lines"], t["remote_frames"], t["error_frames"]) == (3, 2, 1)
    p = faulty_section["parse"]
    assert p["first_bad_lines"] == ["drive.log:3", "drive.log:17", "drive.log:99"]
    assert p["bad_examples"][0] == "drive.log: line 3: no timestamp: garbage"


def test_every_frame_is_accounted_for(db, faulty_section):
    a = faulty_section["accounting"]
    n = sum(r["frames"] for r in faulty_section["ids"])
    assert a["frames_in_table"] == n == faulty_section["frames"]
    assert a["unknown_id_frames"] == 9 and a["short_frames_dropped"] == len(WHEEL_SHORT)
    assert a["decoded_frames"] == n - 9 - len(WHEEL_SHORT)
    assert a["balanced"] is True
    assert a["records_read"] == n + 3 + 2 + 1


def test_rates_against_nominal_and_measured(faulty_section):
    sas = _by_id(faulty_section, "can0", 0x2B0)
    assert sas["nominal_rate_hz"] == pytest.approx(100.0) and sas["nominal_period_ms"] == 10
    # 197 frames over 1.99 s (frames 0..199 minus 3 inner ones)
    assert sas["rate_hz"] == pytest.approx(196 / 1.99)
    assert sas["dlcs"] == [5, 8]
    assert _by_id(faulty_section, "can1", 0x73)["nominal_rate_hz"] == pytest.approx(50.0)
    assert _by_id(faulty_section, "can0", 0x123)["nominal_rate_hz"] is None


def test_clean_drive_reports_no_faults(db):
    frames = concat_frames(_clean(db).values())
    sec = can_quality(frames, None, cantools.database.load_file(str(DBC)))
    t = sec["totals"]
    for k in (
        "counter_jumps",
        "frames_lost",
        "counter_repeats",
        "checksum_failures",
        "checksum_failures_unverified",
        "magic_mismatches",
        "unknown_id_frames",
        "short_frames",
        "dlc_mismatch_frames",
        "gaps",
    ):
        assert t[k] == 0, k
    assert t["checksums_checked"] == 200 and t["checksums_checked_unverified"] == 400
    assert sec["accounting"]["balanced"] and sec["accounting"]["decoded_frames"] == frames.height


def test_counter_repeat_and_decoded_result_reuse(db):
    sas = _stream(db, "SAS11", 50, 10, 9)
    rep = sas.slice(10, 1).with_columns(pl.col("t_ns") + 5 * MS)  # a retransmission: same counter, 5 ms later
    frames = concat_frames([sas, rep])
    dbcs = load_dbcs([str(DBC)])
    sec = can_quality(frames, None, dbcs, decoded=decode_frames(frames, dbcs))
    c = _by_id(sec, "can0", 0x2B0)["counter"]
    assert (c["repeats"], c["jumps"], c["frames_lost"]) == (1, 0, 0)


def test_field_extraction_matches_cantools_both_byte_orders():
    dbc = """VERSION ""
BS_:
BU_: A
BO_ 291 M: 8 A
 SG_ BE12 : 11|12@0+ (1,0) [0|4095] "" A
 SG_ BE4 : 63|4@0+ (1,0) [0|15] "" A
 SG_ LE13 : 29|13@1+ (1,0) [0|8191] "" A
 SG_ LE3 : 56|3@1+ (1,0) [0|7] "" A
"""
    db = cantools.database.load_string(dbc, "dbc")
    msg = db.get_message_by_name("M")
    payload = np.random.default_rng(0).integers(0, 256, (300, 8), dtype=np.uint8)
    truth = [msg.decode(bytes(row), decode_choices=False) for row in payload]
    for sig in msg.signals:
        got = field_raw(payload, field_bits(sig))
        assert got.tolist() == [int(t[sig.name]) for t in truth], sig.name


def test_stale_from_vehicle():
    from pipeline.vehicle.signal_map import load_vehicle

    stale = stale_s_from_vehicle(load_vehicle(ROOT / "dbc" / "kia_soul_ev" / "vehicle.yaml"))
    assert (
        stale["WHEEL_SPEEDS"] == 0.1
        and stale["SAS11"] == 0.1
        and set(stale) >= {"ESP12", "MDPS12", "E_EMS11"}
    )


# ------------------------------------------------------------------------------------------ timeline


def _timeline_report() -> dict:
    t0 = 5_000_000_000
    ch = dict(rule="linear", stale_s=0.1, required=True, out_of_order=0, duplicates=0, non_finite=0)
    return {
        "rate_hz": 10.0,
        "period_ns": 100_000_000,
        "t0_ns": t0,
        "grid_rows": 100,
        "rows": 80,
        "invalid_rows": 20,
        "channels": {
            "speed": {
                **ch,
                "samples": 90,
                "first_ns": t0,
                "last_ns": t0 + 9_900_000_000,
                "coverage": 0.8,
                "gaps": 1,
                "longest_gap_s": 2.0,
                "gap_positions_ns": [[t0 + 3_000_000_000, t0 + 5_000_000_000]],
                "duplicates": 2,
            },
            "steer": {
                **ch,
                "samples": 100,
                "first_ns": t0,
                "last_ns": t0 + 9_900_000_000,
                "coverage": 1.0,
                "gaps": 0,
                "longest_gap_s": 0.0,
                "gap_positions_ns": [],
            },
            "yaw_rate": {
                **ch,
                "required": False,
                "samples": 0,
                "first_ns": None,
                "last_ns": None,
                "coverage": 0.0,
                "gaps": 0,
                "longest_gap_s": 0.0,
                "gap_positions_ns": [],
            },
        },
        "missing_channels": ["accel_lon"],
        "ignored_channels": [],
        "segments": 2,
        "segment_lengths": [30, 50],
        "clipped": {"steer_rad": 4, "throttle": 0},
        "frames_given": 100,
        "frame_rows_matched": 75,
        "frames_used": 75,
        "pose_coverage": None,
        "notes": [],
    }


def test_timeline_section_from_report_dict():
    tq = timeline_quality(_timeline_report())
    assert (tq["rows"], tq["grid_rows"], tq["coverage"]) == (80, 100, 0.8)
    s = tq["segments"]
    assert s["count"] == 2 and s["lengths_rows"] == [30, 50]
    assert (s["shortest_s"], s["longest_s"], s["total_s"]) == pytest.approx((3.0, 5.0, 8.0))
    assert s["spans_source"].startswith("channel gaps")
    assert np.allclose(s["spans_s"], [[0.0, 3.0], [5.0, 9.9]], rtol=0, atol=1e-9)
    assert tq["channel_gaps"] == 1 and np.allclose(tq["channels"]["speed"]["first_gaps_s"], [[3.0, 5.0]])
    assert tq["channels"]["speed"]["duplicates"] == 2
    assert tq["missing_channels"] == ["accel_lon"] and tq["empty_channels"] == ["yaw_rate"]
    assert tq["clipped_total"] == 4 and tq["camera"]["rows_without_frame"] == 5


def test_timeline_spans_exact_and_reconstructed_agree():
    """A real build_timeline run: segment spans from the table equal those rebuilt from the report's gaps."""
    from pipeline.timeline.resample import build_timeline
    from pipeline.vehicle.signal_map import load_vehicle

    vehicle = load_vehicle(ROOT / "dbc" / "kia_soul_ev" / "vehicle.yaml")
    t = T0 + np.arange(0, 1000, dtype=np.int64) * 10 * MS  # 10 s at 100 Hz
    channels = {}
    for name, ch in vehicle.channels.items():
        if not ch.required:
            continue
        tt = t[(t < T0 + 4_000 * MS) | (t >= T0 + 4_500 * MS)] if name == "steering_torque" else t
        channels[name] = (tt, np.full(tt.size, ch.from_si(np.mean(ch.range))))
    df, report = build_timeline(channels, vehicle, rate_hz=20.0)
    exact = timeline_quality(report.to_dict(), df)
    approx = timeline_quality(report.to_dict())
    assert exact["segments"]["count"] == report.segments == 2
    assert exact["segments"]["spans_source"] == "timeline"
    assert len(approx["segments"]["spans_s"]) == 2
    assert np.allclose(exact["segments"]["spans_s"], approx["segments"]["spans_s"], atol=0.05 + 1e-9)
    assert exact["channels"]["steering_torque"]["gaps"] == 1


# ------------------------------------------------------------------------------------------ video


def test_video_section_from_report_dict():
    rep = VideoReport(
        "front.mp4",
        opened=True,
        frames_decoded=95,
        frames_expected=100,
        container_frames=100,
        fps=30.0,
        width=320,
        height=160,
        dropped=[3, 4, 5, 10, 99],
        out_of_order=1,
        beyond_expected=0,
    )
    vq = video_quality(rep.to_dict())
    assert vq["dropped"] == 5 and vq["dropped_ranges"] == [[3, 5], [10, 10], [99, 99]]
    assert vq["duplicated_or_out_of_order"] == 1 and vq["decoded_fraction"] == pytest.approx(0.95)
    assert vq["size"] == [320, 160]


# ------------------------------------------------------------------------------------------ files


def _leaves(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _leaves(v)
    else:
        yield obj


def test_report_files_exist_parse_and_are_deterministic(tmp_path, db, faulty_section):
    drives = [
        drive_quality(
            "sim",
            "001",
            can=faulty_section,
            timeline=timeline_quality(_timeline_report()),
            video=video_quality(
                VideoReport("v.mp4", opened=True, frames_decoded=9, frames_expected=10, dropped=[4]).to_dict()
            ),
        ),
        drive_quality("sim", "000", can=can_quality(concat_frames(_clean(db).values()), None, str(DBC))),
    ]
    assert list(drives[0]) == ["quality_version", "dataset", "drive", "totals", "can", "timeline", "video"]
    out = write_quality_report(drives, tmp_path / "q")
    q = tmp_path / "q"
    for d in ("000", "001"):
        assert (q / "sim" / f"{d}.json").is_file()
        assert (q / "sim" / f"{d}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    loaded = json.loads((q / "sim" / "001.json").read_text())
    assert loaded == json.loads(json.dumps(drives[0]))
    assert loaded["totals"]["can_frames_lost"] == 33 and loaded["totals"]["video_dropped"] == 1
    summary = json.loads((q / "summary.json").read_text())
    assert all(isinstance(v, int | float) and not isinstance(v, bool) for v in _leaves(summary))
    assert summary["total"]["drives"] == 2
    assert summary["total"]["can_checksum_failures"] == 4
    assert summary["drives"]["sim/000"]["can_checksum_failures"] == 0
    md = (q / "summary.md").read_text()
    assert "## sim/000" in md and "## sim/001" in md and md.index("## sim/000") < md.index("## sim/001")
    assert "line 17: bad id: (1.0) can0 XYZ#00" in md and "ASSUMPTION" in md
    assert out["summary_md"] == q / "summary.md" and len(out["plots"]) == 2
    first = {p: p.read_bytes() for p in q.rglob("*") if p.is_file()}
    write_quality_report(drives, q)
    assert {p: p.read_bytes() for p in q.rglob("*") if p.is_file()} == first
    assert not [p for p in q.rglob("*.tmp")]


def test_bad_drive_names_refused():
    with pytest.raises(ValueError, match="plain file name"):
        drive_quality("sim", "../etc")
