"""`decode_files`: chunked (streaming) decoding gives exactly the files of a whole-recording decode.

The log is written by python-can's CanutilsLogWriter (independent producer) with frames on two buses,
CAN FD and extended ids, remote and error frames, ids no DBC knows, and then gets junk, comment, blank
and CRLF lines at known line numbers and a stretch whose clock jumps back. Tiny text chunks and chunk
sizes force many chunks (and the threaded parser); the result must equal both the whole-file decode and
the frames-table path (read_inputs -> decode_frames -> write_messages), file by file and value by value,
with the bad-line numbers where they were put. Since those all run the same decoder, the values are
also checked against cantools' decode_message on each frame's payload, frame by frame.
"""

from __future__ import annotations

import random
from pathlib import Path

import can
import cantools
import polars as pl
import pyarrow.parquet as pq
import pytest
from cantools.database.can import Database, Message, Signal
from cantools.database.conversion import BaseConversion

from pipeline.dbc import decode_frames, load_dbcs, summary_dict, write_messages
from pipeline.frames import candump
from pipeline.ingest.decode_files import decode_files, read_inputs

T0 = 1_700_000_000.0
JUNK = ["this is not a frame", "(1700000000.000001) can0 12G#00", "(1700000000.000001) can0 123#0"]


def _dbc(path: Path) -> Path:
    msgs = [
        Message(0x100, "SPEED", 8,
                [Signal("speed", 0, 16, conversion=BaseConversion.factory(0.01, 0), unit="m/s"),
                 Signal("gear", 16, 3)]),
        Message(0x101, "BRAKE", 4, [Signal("pressure", 7, 12, byte_order="big_endian", is_signed=True)]),
        Message(0x18FEF100, "ENGINE", 8, [Signal("rpm", 0, 16, conversion=BaseConversion.factory(0.125, 0))],
                is_extended_frame=True),
        Message(0x300, "FDMSG", 64, [Signal("a", 0, 32), Signal("b", 480, 32, is_signed=True)], is_fd=True),
        Message(0x200, "MUXED", 8, [
            Signal("sel", 0, 4, is_multiplexer=True),
            Signal("x", 8, 8, multiplexer_ids=[1], multiplexer_signal="sel"),
            Signal("y", 8, 16, multiplexer_ids=[2], multiplexer_signal="sel",
               conversion=BaseConversion.factory(0.5, 0)),
        ]),
    ]
    text = Database(msgs).as_dbc_string()
    cantools.database.load_string(text, database_format="dbc")  # it must load strictly
    path.write_text(text)
    return path


def _messages(rng: random.Random, n: int) -> list[can.Message]:
    out, t = [], T0
    for _ in range(n):
        t += rng.uniform(1e-5, 2e-3)
        ch = rng.choice(["can0", "can1"])
        r = rng.random()
        if r < 0.02:
            out.append(can.Message(timestamp=t, channel=ch, is_error_frame=True))
        elif r < 0.04:
            out.append(can.Message(timestamp=t, channel=ch, arbitration_id=0x100, is_extended_id=False,
                                   is_remote_frame=True, dlc=8))
        elif r < 0.10:
            out.append(can.Message(timestamp=t, channel=ch, arbitration_id=0x300, is_extended_id=False,
                                   is_fd=True, data=bytes(rng.randrange(256) for _ in range(64))))
        elif r < 0.18:
            out.append(can.Message(timestamp=t, channel=ch, arbitration_id=0x18FEF100, is_extended_id=True,
                                   data=bytes(rng.randrange(256) for _ in range(8))))
        else:
            fid = rng.choice([0x100, 0x100, 0x101, 0x200, 0x555])
            # some DLC mismatches
            n_bytes = {0x101: 4}.get(fid, 8) if rng.random() > 0.03 else rng.randrange(9)
            data = bytes(rng.randrange(256) for _ in range(n_bytes))
            if fid == 0x200:
                data = bytes([rng.choice([1, 2, 3])]) + data[1:]
            out.append(can.Message(timestamp=t, channel=ch, arbitration_id=fid, is_extended_id=False,
                                   data=data))
    return out


def _write_log(path: Path, msgs: list[can.Message], rng: random.Random) -> list[int]:
    """Write with python-can, then add junk/comment/blank/CRLF lines and drop most direction columns;
    returns the junk lines' numbers."""
    raw = path.with_suffix(".raw")
    with can.CanutilsLogWriter(str(raw)) as writer:
        for m in msgs:
            writer.on_message_received(m)
    lines = raw.read_text().splitlines()
    raw.unlink()
    out, bad = [], []
    for ln in lines:
        r = rng.random()
        if r < 0.004:
            out.append(rng.choice(JUNK))
            bad.append(len(out))
        elif r < 0.008:
            out.append("# a comment")
        elif r < 0.012:
            out.append("")
        # python-can writes the direction; candump does not
        if ln.endswith((" R", " T")) and rng.random() < 0.7:
            ln = ln[:-2]
        out.append(ln + ("\r" if rng.random() < 0.01 else ""))
    path.write_bytes(("\n".join(out) + "\n").encode())
    return bad


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """(folder, log, bad line numbers, loaded DBC, the python-can messages in the order written)."""
    d = tmp_path_factory.mktemp("decode_files")
    rng = random.Random(5)
    msgs = _messages(rng, 6000)
    # a stretch whose clock jumps back 0.5 s: later chunks start before earlier ones end
    back = [can.Message(timestamp=m.timestamp - 0.5, channel=m.channel, arbitration_id=m.arbitration_id,
                        is_extended_id=m.is_extended_id, is_fd=m.is_fd, data=m.data,
                        is_remote_frame=m.is_remote_frame, is_error_frame=m.is_error_frame, dlc=m.dlc)
            for m in msgs[4000:4600]]
    log = d / "drive.log"
    written = msgs[:4600] + back + msgs[4600:]
    bad = _write_log(log, written, rng)
    dbcs = load_dbcs([str(_dbc(d / "test.dbc"))])
    return d, log, bad, dbcs, written


@pytest.fixture(scope="module")
def setup(recording):
    return recording[:4]


def _files(out: Path) -> dict[str, tuple[pl.DataFrame, dict, dict]]:
    got = {}
    for p in sorted(out.iterdir()):
        assert p.suffix == ".parquet" and not p.name.startswith("."), p  # no temporary files left
        assert p.stat().st_mode & 0o777 == 0o644, oct(p.stat().st_mode)  # readable, like core.atomic's
        schema = pq.read_schema(p)
        fields = {f.name: dict(f.metadata or {}) for f in schema}
        got[p.name] = (pl.read_parquet(p), dict(schema.metadata), fields)
    return got


def _assert_same_files(a: Path, b: Path) -> None:
    fa, fb = _files(a), _files(b)
    assert sorted(fa) == sorted(fb)
    for name in fa:
        assert fa[name][0].equals(fb[name][0]), name
        assert fa[name][1] == fb[name][1], name  # file metadata, n2c.counts included
        assert fa[name][2] == fb[name][2], name  # units and the other column metadata


def test_chunked_equals_whole_and_table_path(setup, tmp_path, monkeypatch):
    d, log, bad, dbcs = setup
    import pipeline.dbc.write as write

    resorted: list[Path] = []
    real_resort = write._resort_by_time
    monkeypatch.setattr(write, "_resort_by_time", lambda src, dst, opts: (resorted.append(src),
                                                                           real_resort(src, dst, opts)))
    whole = decode_files([log], dbcs, tmp_path / "whole", chunk_frames=None)
    assert resorted == []  # one chunk: every message is time-sorted as it is decoded
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 4096)  # ~90 lines per text chunk: many chunks, threads
    chunked = decode_files([log], dbcs, tmp_path / "chunked", chunk_frames=500)
    assert len(resorted) >= 3  # the clock jump made later chunks start before earlier ones ended
    _assert_same_files(tmp_path / "whole", tmp_path / "chunked")
    assert chunked.summary == whole.summary and chunked.frames == whole.frames
    assert [r.to_dict() for r in chunked.reports] == [r.to_dict() for r in whole.reports]
    rep = chunked.reports[0]
    assert rep.bad_lines == bad  # file-global line numbers, where the junk was put
    assert any("stable-sorted by t_ns" in n for n in rep.notes)

    # the frames-table path: read_frames (global time sort) -> decode_frames -> write_messages
    frames, reports = read_inputs([log])
    res = decode_frames(frames, dbcs)
    write_messages(res, tmp_path / "table", dbc_sha256=dbcs.sha256, source=str(log))
    _assert_same_files(tmp_path / "whole", tmp_path / "table")
    assert summary_dict(res) == whole.summary
    assert reports[0].to_dict() == rep.to_dict()
    assert set(whole.summary["by_message"]) == {"SPEED", "BRAKE", "ENGINE", "FDMSG", "MUXED"}
    speed = pl.read_parquet(tmp_path / "chunked" / "SPEED.parquet")
    assert speed["bus"].unique().sort().to_list() == ["can0", "can1"]  # one message, two buses, merged
    assert speed["t_ns"].is_sorted()


def _cantools_tables(dbc: Path, written: list[can.Message]) -> dict[str, pl.DataFrame]:
    """What cantools makes of every frame python-can wrote: per message, rows of (t_ns, bus, every signal)
    in time order (stable: file order among equal times); frames shorter than the message are left out."""
    db = cantools.database.load_file(dbc)
    rows: dict[str, list[dict]] = {m.name: [] for m in db.messages}
    for m in written:
        if m.is_error_frame or m.is_remote_frame:
            continue
        try:
            msg = db.get_message_by_frame_id(m.arbitration_id)
        except KeyError:
            continue
        if msg.is_extended_frame != m.is_extended_id or len(m.data) < msg.length:
            continue
        sec, frac = f"{m.timestamp:f}".split(".")  # the text python-can wrote, to the microsecond
        row = {"t_ns": (int(sec) * 10**6 + int(frac)) * 1000, "bus": m.channel}
        row |= dict.fromkeys((s.name for s in msg.signals), None)
        try:
            row |= db.decode_message(m.arbitration_id, bytes(m.data), decode_choices=False)
        except cantools.database.errors.DecodeError:
            assert msg.name == "MUXED"  # cantools refuses an unknown multiplexer value: no x, no y ...
            row["sel"] = m.data[0] & 0x0F  # ... and sel, the low nibble of byte 0, as a number
        rows[msg.name].append(row)
    return {name: pl.DataFrame(r, infer_schema_length=None).sort("t_ns", maintain_order=True)
            for name, r in rows.items() if r}


def _assert_values_as_cantools(out: Path, expected: dict[str, pl.DataFrame]) -> None:
    files = sorted(p.stem for p in out.glob("*.parquet"))
    assert files == sorted(expected) == ["BRAKE", "ENGINE", "FDMSG", "MUXED", "SPEED"]
    for name in files:
        got, want = pl.read_parquet(out / f"{name}.parquet"), expected[name]
        assert got.columns == want.columns, name
        assert got.height == want.height, (name, got.height, want.height)
        assert got["t_ns"].to_list() == want["t_ns"].to_list(), name
        assert got["bus"].to_list() == want["bus"].to_list(), name
        for col in want.columns[2:]:
            g, w = got[col].to_list(), want[col].to_list()
            bad = [i for i, (x, y) in enumerate(zip(g, w, strict=True)) if x != y or type(x) is not type(y)]
            assert not bad, (f"{name}.{col}: row {bad[0]} n2c={g[bad[0]]!r} cantools={w[bad[0]]!r} "
                             f"({len(bad)} rows)")


def test_decoded_values_are_cantools_values_frame_by_frame(recording, tmp_path, monkeypatch):
    """The files (whole and chunked) hold, for every frame python-can wrote, what cantools' decode_message
    gives for its payload: signed big-endian BRAKE.pressure, the 64-byte FD frame, the extended id, the
    multiplexed x/y (null where cantools leaves them out), every signal of every message."""
    d, log, bad, dbcs, written = recording
    expected = _cantools_tables(d / "test.dbc", written)
    pressure = expected["BRAKE"]["pressure"]
    assert pressure.min() < -1000 and pressure.max() > 1000  # both signs, far from zero: a flip shows
    assert expected["MUXED"]["x"].null_count() > 0 and expected["MUXED"]["y"].null_count() > 0
    assert (expected["MUXED"]["sel"] == 3).any()  # frames cantools refuses are in the log too
    decode_files([log], dbcs, tmp_path / "whole", chunk_frames=None)
    _assert_values_as_cantools(tmp_path / "whole", expected)
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 4096)
    decode_files([log], dbcs, tmp_path / "chunked", chunk_frames=500)
    _assert_values_as_cantools(tmp_path / "chunked", expected)


def test_counts_in_metadata_are_totals(setup, tmp_path, monkeypatch):
    d, log, bad, dbcs = setup
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 8192)
    out = decode_files([log], dbcs, tmp_path / "o", chunk_frames=700)
    import json

    for name, m in out.summary["by_message"].items():
        meta = pq.read_schema(tmp_path / "o" / f"{name}.parquet").metadata
        counts = json.loads(meta[b"n2c.counts"])
        assert counts == {k: m[k] for k in counts}
        assert pq.read_metadata(tmp_path / "o" / f"{name}.parquet").num_rows == m["decoded"]


def test_several_inputs_chunked_equal_the_concatenated_table(setup, tmp_path, monkeypatch):
    d, log, bad, dbcs = setup
    second = tmp_path / "second.log"
    rng = random.Random(9)
    _write_log(second, _messages(rng, 1500), rng)
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 4096)
    out = decode_files([log, second], dbcs, tmp_path / "chunked", chunk_frames=400)
    frames, reports = read_inputs([log, second])
    res = decode_frames(frames, dbcs)
    write_messages(res, tmp_path / "table", dbc_sha256=dbcs.sha256, source=f"{log},{second}")
    _assert_same_files(tmp_path / "chunked", tmp_path / "table")
    assert out.summary == summary_dict(res)
    assert [r.to_dict() for r in out.reports] == [r.to_dict() for r in reports]


def test_failure_leaves_nothing_behind(setup, tmp_path, monkeypatch):
    d, log, bad, dbcs = setup
    from pipeline.dbc.decode import FrameDecoder

    calls = {"n": 0}
    real = FrameDecoder.decode_grouped

    def failing(self, parts, **kw):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("disk full (simulated)")
        return real(self, parts, **kw)

    monkeypatch.setattr(FrameDecoder, "decode_grouped", failing)
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 4096)
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="simulated"):
        decode_files([log], dbcs, out, chunk_frames=300)
    assert calls["n"] == 3
    assert list(out.iterdir()) == []  # earlier chunks were written to temporary files, now removed


def test_bad_input_is_a_clear_error_and_writes_nothing(tmp_path, setup):
    d, log, bad, dbcs = setup
    junk = tmp_path / "junk.log"
    junk.write_text("\n".join(JUNK) + "\n")
    from pipeline.frames.schema import FrameReadError

    with pytest.raises(FrameReadError, match="junk.log: no line parses as a candump log"):
        decode_files([junk], dbcs, tmp_path / "out", fmt="candump", chunk_frames=10)
    assert list((tmp_path / "out").iterdir()) == []


def test_j1939_source_addresses_merge_like_the_table_path(tmp_path, monkeypatch):
    """One PGN, several source addresses: several keys per message, merged in file order, with j1939_sa."""
    db = Database([Message(0x18FEF100, "EEC1", 8,
                           [Signal("rpm", 24, 16, conversion=BaseConversion.factory(0.125, 0))],
                           is_extended_frame=True)])
    dbc = tmp_path / "j.dbc"
    dbc.write_text(db.as_dbc_string())
    rng = random.Random(3)
    msgs, t = [], T0
    for _ in range(3000):
        t += rng.uniform(1e-5, 1e-3)
        fid = 0x18FEF100 | rng.choice([0x00, 0x17, 0x3D]) | (rng.choice([3, 6]) << 26)  # priority, SA vary
        msgs.append(can.Message(timestamp=t, channel="can0", arbitration_id=fid & 0x1FFFFFFF,
                                is_extended_id=True, data=bytes(rng.randrange(256) for _ in range(8))))
    log = tmp_path / "j.log"
    _write_log(log, msgs, rng)
    dbcs = load_dbcs([str(dbc)])
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 4096)
    out = decode_files([log], dbcs, tmp_path / "chunked", j1939=True, chunk_frames=300)
    frames, _ = read_inputs([log])
    res = decode_frames(frames, dbcs, j1939=True)
    write_messages(res, tmp_path / "table", dbc_sha256=dbcs.sha256, source=str(log))
    _assert_same_files(tmp_path / "chunked", tmp_path / "table")
    assert out.summary == summary_dict(res)
    got = pl.read_parquet(tmp_path / "chunked" / "EEC1.parquet")
    assert sorted(got["j1939_sa"].unique().to_list()) == [0x00, 0x17, 0x3D] and got.height == len(msgs)


def test_process_start_up_defers_python_can_pandas_and_asammdf():
    """What `n2c decode` start-up leaves out: python-can (until cantools.tester or a BLF/ASC/TRC/MF4 reader
    needs it, then without asammdf), pandas and pyarrow.compute (the Arrow -> polars hand-off avoids them)."""
    import subprocess
    import sys

    code = """
import gc, sys
from pipeline.core.startup import polars_from_numpy, preload_can_without_mf4
preload_can_without_mf4()
assert "cantools" in sys.modules and "can" not in sys.modules
import numpy as np
s = polars_from_numpy(np.arange(5), "x", valid=np.array([1, 1, 0, 1, 1], bool))
assert s.name == "x" and s.to_list() == [0, 1, None, 3, 4]
assert "pandas" not in sys.modules and "pyarrow.compute" not in sys.modules and "numpy.ma" not in sys.modules
import cantools
assert cantools.tester.Tester.__name__ == "Tester"  # the lazy tester loads on first use ...
assert "can" in sys.modules and "asammdf" not in sys.modules  # ... and python-can comes without asammdf
assert gc.get_threshold()[0] >= 20000
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_columns_that_always_hold_a_value_are_required(setup, tmp_path):
    """t_ns, bus and signals outside any multiplexer are declared required (not nullable) in the Parquet
    schema; multiplexed signals are nullable and do hold nulls; with allow_truncated everything may be
    null."""
    from pipeline.dbc import decode_frames

    d, log, bad, dbcs = setup
    decode_files([log], dbcs, tmp_path / "o", chunk_frames=700)
    nullable = {}
    for f in sorted((tmp_path / "o").glob("*.parquet")):
        t = pq.read_table(f)
        for field, col in zip(t.schema, t.columns, strict=True):
            nullable[(f.stem, field.name)] = field.nullable
            if not field.nullable:
                assert col.null_count == 0, (f.stem, field.name)
    assert not nullable[("SPEED", "t_ns")] and not nullable[("SPEED", "bus")]
    assert not nullable[("SPEED", "speed")] and not nullable[("MUXED", "sel")]
    assert nullable[("MUXED", "x")] and nullable[("MUXED", "y")]
    muxed = pl.read_parquet(tmp_path / "o" / "MUXED.parquet")
    assert muxed["x"].null_count() > 0 and muxed["y"].null_count() > 0
    frames, _ = read_inputs([log])
    loose = decode_frames(frames, dbcs, allow_truncated=True).messages["SPEED"].arrow.schema
    assert [f.name for f in loose if not f.nullable] == ["t_ns", "bus"]


def test_help_imports_no_heavy_library():
    """`n2c --help` (and bad arguments) answer at once: numpy, pyarrow, polars and cantools stay unloaded."""
    import subprocess
    import sys

    code = """
import contextlib, io, sys
from pipeline.cli import main
with contextlib.redirect_stdout(io.StringIO()) as out, contextlib.suppress(SystemExit):
    main(["--help"])
assert "decode" in out.getvalue()
print(sorted(m for m in ("numpy", "pyarrow", "polars", "cantools", "tqdm") if m in sys.modules))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_decode_of_a_candump_log_imports_no_polars(tmp_path):
    """`n2c decode` of a clean candump log is numpy + pyarrow only (polars' import alone was a tenth of the
    whole process); the files it writes still read back in polars with the bus of every frame."""
    import subprocess
    import sys

    dbc = _dbc(tmp_path / "t.dbc")
    lines = [f"({T0 + i * 1e-3:.6f}) can{i % 3 % 2} 100#{i % 256:02X}{(3 * i) % 256:02X}000000000000\n"
             for i in range(300)]
    log = tmp_path / "clean.log"
    log.write_text("".join(lines))
    code = f"""
import sys
from pipeline.cli import main
rc = main(["decode", "--quiet", "--dbc", {str(dbc)!r}, {str(log)!r}, "--out", {str(tmp_path / "o")!r}])
assert rc == 0
assert "polars" not in sys.modules, "polars was imported"
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr
    got = pl.read_parquet(tmp_path / "o" / "SPEED.parquet")
    assert got["bus"].to_list() == [f"can{i % 3 % 2}" for i in range(300)]
    assert got["speed"].to_list() == [((i % 256) | (((3 * i) % 256) << 8)) * 0.01 for i in range(300)]


def test_decoding_leaves_no_reference_cycles(setup, tmp_path, monkeypatch):
    """Decoded columns must be freed by reference counting as each chunk is done: a reference cycle (say, a
    recursive closure holding them) would keep every chunk alive until the cyclic collector happens to run."""
    import gc

    d, log, bad, dbcs = setup
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 8192)
    gc.collect()
    gc.disable()
    gc.set_debug(gc.DEBUG_SAVEALL)
    try:
        decode_files([log], dbcs, tmp_path / "o", chunk_frames=500)
        gc.collect()
        ours = [o for o in gc.garbage
                if callable(o) and getattr(o, "__module__", "") and o.__module__.startswith("pipeline")]
    finally:
        gc.set_debug(0)
        gc.garbage.clear()
        gc.enable()
    assert ours == [], [getattr(o, "__qualname__", o) for o in ours]
