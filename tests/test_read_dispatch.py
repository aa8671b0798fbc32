"""`read_frames` picks the right reader for every format and extension, .gz included, and fails clearly.

Inputs are written by independent producers (python-can's writers, mcap's writer, SavvyCAN's CSV
layout); every format carries the same frames, so each detection is checked against one truth.
"""

from __future__ import annotations

import gzip
import json
import shutil

import can
import pytest
from mcap.writer import Writer as McapWriter

from pipeline.frames.read import FORMATS, detect_format, read_frames
from pipeline.frames.schema import FRAMES_SCHEMA, FrameReadError
from tests.test_pycan_formats import local_tz, mf4_available

T0_S = 1_700_000_000.25
T0_NS = 1_700_000_000_250_000_000
TRUTH = [  # (offset us, id, extended, data) on CAN channel 0
    (0, 0x123, False, b"\x01\x02"),
    (1500, 0x18DAF110, True, b"\xde\xad\xbe\xef"),
    (3000, 0x7FF, False, b""),
    (4500, 0x200, False, bytes(range(8))),
]


def messages():
    return [
        can.Message(timestamp=T0_S + us / 1e6, arbitration_id=i, is_extended_id=e, data=d, channel=0)
        for us, i, e, d in TRUTH
    ]


def check(frames, bus: str):
    assert frames.schema == FRAMES_SCHEMA
    want_ns = [T0_NS + us * 1000 for us, *_ in TRUTH]  # within 1 us: float64 seconds inside python-can
    assert all(abs(a - b) <= 1000 for a, b in zip(frames["t_ns"].to_list(), want_ns, strict=True))
    assert frames["id"].to_list() == [i for _, i, _, _ in TRUTH]
    assert frames["extended"].to_list() == [e for _, _, e, _ in TRUTH]
    assert frames["data"].to_list() == [d for *_, d in TRUTH]
    assert set(frames["bus"].to_list()) == {bus}


def python_can_file(writer_cls, path):
    writer = writer_cls(str(path))
    for m in messages():
        writer.on_message_received(m)
    writer.stop()
    return path


def gvret_file(path):
    lines = ["Time Stamp,ID,Extended,Dir,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8"]
    for us, i, e, d in TRUTH:
        data = [f"{b:02X}" for b in d] + ["00"] * (8 - len(d))
        lines.append(
            f"{int(T0_S * 1e6) + us},{i:08X},{'true' if e else 'false'},Rx,0,{len(d)},{','.join(data)},"
        )
    path.write_text("\n".join(lines) + "\n")
    return path


def mcap_file(path):
    with path.open("wb") as fh:
        writer = McapWriter(fh)
        writer.start()
        cid = writer.register_channel("/can0", "json", 0)
        for us, i, e, d in TRUTH:
            t = T0_NS + us * 1000
            writer.add_message(
                cid,
                log_time=t,
                publish_time=t,
                data=json.dumps(
                    {"timestamp": t, "id": i, "extended": e, "data": list(d), "bus": "0"}
                ).encode(),
            )
        writer.finish()
    return path


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    d = tmp_path_factory.mktemp("samples")
    with local_tz("UTC"):  # python-can's ASC writer stamps local time
        files = {
            "asc": (python_can_file(can.ASCWriter, d / "drive.asc"), "1"),
            "blf": (python_can_file(can.BLFWriter, d / "drive.blf"), "1"),
            "trc": (python_can_file(can.TRCWriter, d / "drive.trc"), "1"),
            "gvret": (gvret_file(d / "drive.csv"), "0"),
            "mcap": (mcap_file(d / "drive.mcap"), "0"),
            "candump": (python_can_file(can.CanutilsLogWriter, d / "drive.log"), "can0"),
        }
        if mf4_available():
            files["mf4"] = (python_can_file(can.MF4Writer, d / "drive.mf4"), "0")
    return files


ALL = ["asc", "blf", "trc", "mf4", "gvret", "mcap", "candump"]


def test_formats_tuple():
    assert FORMATS[0] == "auto"
    assert set(FORMATS) == {"auto", "candump", "candump-console", "asc", "blf", "trc", "mf4", "gvret", "mcap"}


@pytest.mark.parametrize("fmt", ALL)
def test_auto_detection(samples, fmt):
    if fmt == "candump":
        pytest.importorskip("pipeline.frames.candump")
    if fmt not in samples:
        pytest.skip("asammdf not installed")
    path, bus = samples[fmt]
    assert detect_format(path) == fmt
    frames, report = read_frames(path)
    check(frames, bus)
    assert report.notes[0] == f"format detected: {fmt}"
    forced, _ = read_frames(path, format=fmt)
    assert forced.equals(frames)


@pytest.mark.parametrize("fmt", ALL)
def test_gzipped_copies(samples, tmp_path, fmt):
    if fmt == "candump":
        pytest.importorskip("pipeline.frames.candump")
    if fmt not in samples:
        pytest.skip("asammdf not installed")
    path, bus = samples[fmt]
    gz = tmp_path / (path.name + ".gz")
    gz.write_bytes(gzip.compress(path.read_bytes(), mtime=0))
    assert detect_format(gz) == fmt
    frames, _ = read_frames(gz)
    plain, _ = read_frames(path)
    assert frames.equals(plain)


def test_candump_console_routing(tmp_path):
    pytest.importorskip("pipeline.frames.candump")
    path = tmp_path / "console.txt"
    path.write_text("  can0  123   [2]  01 02\n  can0  124   [1]  FF\n")
    frames, report = read_frames(path, period_s=0.01)
    assert report.notes[0] == "format detected: candump-console"
    assert frames["id"].to_list() == [0x123, 0x124]
    assert frames["data"].to_list() == [b"\x01\x02", b"\xff"]


def test_unknown_extension_content_sniffed(samples, tmp_path):
    blf = tmp_path / "capture.bin"
    shutil.copy(samples["blf"][0], blf)
    assert detect_format(blf) == "blf"
    mcap = tmp_path / "capture.dat"
    shutil.copy(samples["mcap"][0], mcap)
    assert detect_format(mcap) == "mcap"


def test_unknown_and_undetectable_inputs_name_the_file(tmp_path):
    odd = tmp_path / "notes.xyz"
    odd.write_text("hello world\n")
    with pytest.raises(FrameReadError, match=r"notes\.xyz.*unknown extension.*Accepted formats: candump"):
        read_frames(odd)
    csv = tmp_path / "table.csv"
    csv.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(FrameReadError, match=r"table\.csv.*GVRET"):
        read_frames(csv)
    log = tmp_path / "syslog.log"
    log.write_text("Nov 14 22:13:20 host kernel: usb 1-1: new device\n")
    with pytest.raises(FrameReadError, match=r"syslog\.log.*neither a candump"):
        read_frames(log)
    missing = tmp_path / "gone.asc"
    with pytest.raises(FrameReadError, match="gone.asc"):
        read_frames(missing)
    with pytest.raises(FrameReadError, match="unknown format 'pcap'"):
        read_frames(odd, format="pcap")


def test_corrupt_files_name_the_file(samples, tmp_path):
    bad_blf = tmp_path / "bad.blf"
    bad_blf.write_bytes(b"LOGG" + b"\x00" * 10)
    with pytest.raises(FrameReadError, match="bad.blf"):
        read_frames(bad_blf)
    bad_mcap = tmp_path / "bad.mcap"
    bad_mcap.write_bytes(b"\x89MCAP0\r\n" + b"\x01" * 50)
    with pytest.raises(FrameReadError, match="bad.mcap"):
        read_frames(bad_mcap)
    bad_gz = tmp_path / "bad.asc.gz"
    bad_gz.write_bytes(gzip.compress(b"date x\n")[:8])
    with pytest.raises(FrameReadError, match=r"bad\.asc\.gz"):
        read_frames(bad_gz)
    wrong = tmp_path / "wrong.asc"
    shutil.copy(samples["gvret"][0], wrong)
    with pytest.raises(FrameReadError, match="wrong.asc.*not a Vector ASC"):
        read_frames(wrong)


def test_out_of_order_input_is_sorted_and_reported(tmp_path):
    path = tmp_path / "jumbled.csv"
    path.write_text(
        "Time Stamp,ID,Extended,Dir,Bus,LEN,D1\n3000,00000003,false,Rx,0,0,\n"
        "1000,00000001,false,Rx,0,0,\n2000,00000002,false,Rx,0,0,\n"
    )
    frames, report = read_frames(path)
    assert frames["id"].to_list() == [1, 2, 3]
    assert any("stable-sorted" in n for n in report.notes)


def test_the_frames_package_has_no_import_cycle():
    """Readers import their shared helpers from pipeline.frames.common, never the dispatcher that imports
    them; no module of the package is reachable from itself, counting imports inside functions."""
    import ast
    from pathlib import Path

    import pipeline.frames

    root = Path(pipeline.frames.__file__).parent
    modules = {p.stem: p for p in root.glob("*.py") if p.stem != "__init__"}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pipeline.frames"):
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            deps |= ({t.rsplit(".", 1)[-1] for t in targets if t.startswith("pipeline.frames.")}
                     & modules.keys())
        graph[name] = deps - {name}

    def reachable(start: str) -> set[str]:
        seen, todo = set(), list(graph[start])
        while todo:
            m = todo.pop()
            if m not in seen:
                seen.add(m)
                todo.extend(graph[m])
        return seen

    assert "common" in graph["gvret"] and "read" not in graph["gvret"]
    assert [m for m in graph if m in reachable(m)] == []
