"""GVRET / SavvyCAN CSV reader against files built to SavvyCAN's own writer (framefileio.cpp).

`savvycan_csv` mirrors FrameFileIO::saveNativeCSVFile line for line: microsecond timestamp, ID as
8 upper-case hex digits, true/false, Rx/Tx, bus, LEN, then exactly 8 data columns padded with "00"
and a trailing comma. The truth is the random frame list the file was built from.
"""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from pipeline.frames.gvret import read_gvret, sniff_gvret
from pipeline.frames.schema import FrameReadError

HEADER_V2 = "Time Stamp,ID,Extended,Dir,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8"
T0_US = 1_700_000_000_250_000


def random_frames(seed: int, n: int = 300):
    rng = np.random.default_rng(seed)
    t_us = T0_US + np.cumsum(rng.integers(1, 3000, n))
    frames = []
    for i in range(n):
        ext = bool(rng.integers(0, 2))
        frames.append(
            {
                "t_us": int(t_us[i]),
                "id": int(rng.integers(0, 0x1FFFFFFF if ext else 0x7FF)),
                "extended": ext,
                "rx": bool(rng.integers(0, 2)),
                "bus": int(rng.integers(0, 3)),
                "data": bytes(rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8)),
            }
        )
    return frames


def savvycan_line(f) -> str:
    cells = [
        str(f["t_us"]),
        f"{f['id']:08X}",
        "true" if f["extended"] else "false",
        "Rx" if f["rx"] else "Tx",
        str(f["bus"]),
        str(len(f["data"])),
    ]
    cells += [f"{f['data'][k]:02X}" if k < len(f["data"]) else "00" for k in range(8)]
    return ",".join(cells) + ","


def savvycan_csv(frames) -> str:
    return HEADER_V2 + "\n" + "\n".join(savvycan_line(f) for f in frames) + "\n"


def check(table, frames):
    assert table.height == len(frames)
    assert table["t_ns"].to_list() == [f["t_us"] * 1000 for f in frames]
    assert table["id"].to_list() == [f["id"] for f in frames]
    assert table["extended"].to_list() == [f["extended"] for f in frames]
    assert table["bus"].to_list() == [str(f["bus"]) for f in frames]
    assert table["data"].to_list() == [f["data"] for f in frames]
    assert table["dlc"].to_list() == [len(f["data"]) for f in frames]
    assert not table["fd"].any()


def test_savvycan_native_csv(tmp_path):
    frames = random_frames(1)
    path = tmp_path / "log.csv"
    path.write_text(savvycan_csv(frames))
    table, report = read_gvret(path)
    check(table, frames)
    assert report.records == len(frames) and report.frames == len(frames) and report.bad == 0


def test_version1_without_dir_column_and_crlf(tmp_path):
    frames = random_frames(2, 50)
    lines = ["Time Stamp,ID,Extended,Bus,LEN,D1,D2,D3,D4,D5,D6,D7,D8"]
    for f in frames:
        cells = savvycan_line(f).split(",")
        del cells[3]  # no Dir in version 1 files
        lines.append(",".join(cells))
    path = tmp_path / "v1.csv"
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode())
    table, _ = read_gvret(path)
    check(table, frames)


def test_id_spellings_and_short_hex(tmp_path):
    path = tmp_path / "ids.csv"
    path.write_text(
        HEADER_V2 + "\n"
        "1000,0x000001F4,false,Rx,0,2,a,0B,\n"
        "2000,0X18daf110,TRUE,Tx,1,1,ff\n"
        "3000,7ff,False,Rx,0,0,\n"
    )
    table, report = read_gvret(path)
    assert table["id"].to_list() == [0x1F4, 0x18DAF110, 0x7FF]
    assert table["extended"].to_list() == [False, True, False]
    assert table["data"].to_list() == [b"\x0a\x0b", b"\xff", b""]
    assert report.bad == 0
    assert any("capture start" in n for n in report.notes)  # 1000 us is not an epoch time


def test_fd_rows_longer_than_the_header(tmp_path):
    payload = bytes(range(64))
    path = tmp_path / "fd.csv"
    path.write_text(
        HEADER_V2
        + "\n"
        + f"{T0_US},00000123,false,Rx,0,64,"
        + ",".join(f"{b:02X}" for b in payload)
        + ",\n"
        + f"{T0_US + 1},00000124,false,Rx,0,12,"
        + ",".join(["AA"] * 12)
        + "\n"
    )
    table, report = read_gvret(path)
    assert table["data"].to_list() == [payload, b"\xaa" * 12]
    assert table["fd"].to_list() == [True, True]
    assert table["dlc"].to_list() == [64, 12]
    assert report.bad == 0


def test_bad_rows_counted_with_line_numbers(tmp_path):
    good = random_frames(3, 4)
    lines = [
        HEADER_V2,
        savvycan_line(good[0]),
        "",
        savvycan_line(good[1]),
        "garbage,row",  # line 5
        f"{T0_US},00000800,false,Rx,0,1,00,00,00,00,00,00,00,00,",  # line 6: 11-bit id too large
        f"{T0_US},00000100,false,Rx,0,8,00,00,",  # line 7: fewer columns than LEN
        f"{T0_US},00000100,maybe,Rx,0,1,00,",  # line 8: Extended not a bool
        f"{T0_US},00000100,false,Rx,0,2,0G,00,",  # line 9: not hex
        f"{T0_US},00000100,false,Rx,0,10," + ",".join(["00"] * 10),  # line 10: no such FD length
        f"{T0_US},XYZ,false,Rx,0,1,00,",  # line 11: ID not hex
        savvycan_line(good[2]),
        savvycan_line(good[3]),
    ]
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(lines) + "\n")
    table, report = read_gvret(path)
    check(table, good)
    assert report.bad_lines == [5, 6, 7, 8, 9, 10, 11]
    assert report.records == 11
    assert report.bad_examples[0].startswith("line 5:")


def test_not_gvret_and_all_bad_raise_naming_the_file(tmp_path):
    other = tmp_path / "other.csv"
    other.write_text("timestamp,arbitration_id,data\n1,2,3\n")
    with pytest.raises(FrameReadError, match="other.csv"):
        read_gvret(other)
    broken = tmp_path / "broken.csv"
    broken.write_text(HEADER_V2 + "\nx,y,z\nq,r,s\n")
    with pytest.raises(FrameReadError, match="broken.csv.*none of its 2"):
        read_gvret(broken)


def test_sniff_and_gzip(tmp_path):
    frames = random_frames(4, 40)
    text = savvycan_csv(frames)
    assert sniff_gvret(("\ufeff" + text).encode())
    assert not sniff_gvret(b"(1700000000.000000) can0 123#00\n")
    path = tmp_path / "log.csv.gz"
    path.write_bytes(gzip.compress(text.encode(), mtime=0))
    table, _ = read_gvret(path)
    check(table, frames)
