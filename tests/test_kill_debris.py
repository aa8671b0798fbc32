"""A write killed outright (SIGKILL) leaves its hidden temp file or folder behind; the next successful write
of the same output removes it (pipeline.core.atomic.remove_debris), and only it.

The main test kills a real `n2c decode` (its chunked Parquet writer, MessageFiles: temp_path +
move_into_place) while it writes, then decodes again into the same folder: no debris is left and the files
are byte for byte those of a clean decode. The log is made big enough in write time, not in bytes: 300
messages and one row group per 2 MiB text chunk (`--chunk-frames 1`) keep the writer busy for about two
seconds after its first temp file appears, so the kill lands mid-write; the test checks that it did.
Subprocesses blocked inside write_atomic / replace_dir_atomic are killed the same way, and in-process
cases pin the rule that spares the temp files of a writer still at work and of other outputs.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.atomic import move_into_place, replace_dir_atomic, temp_path, write_atomic

N2C = str(Path(sys.executable).with_name("n2c"))
ROOT = Path(__file__).resolve().parents[1]
MESSAGES = 300
FRAMES = 400_000  # 18 MB of candump -L text: 9 chunks of 2 MiB, about 2 s of writing 300 files
TEMP = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")  # what temp_path / replace_dir_atomic name a temp


def _dbc(path: Path) -> Path:
    lines = ['VERSION ""', "", "NS_ :", "", "BS_:", "", "BU_: ECU", ""]
    for m in range(MESSAGES):
        lines += [f"BO_ {0x100 + m} MSG{m}: 8 ECU",
                  ' SG_ a : 0|16@1+ (0.01,0) [0|655.35] "m/s" Vector__XXX',
                  ' SG_ b : 16|16@1- (0.1,0) [-3276.8|3276.7] "deg" Vector__XXX', ""]
    path.write_text("\n".join(lines) + "\n")
    return path


def _candump_log(path: Path, n: int) -> Path:
    """`n` frames at 2 kHz cycling through the DBC's ids, as fixed-width candump -L lines (built in numpy:
    a Python loop would take longer than the decode)."""
    line = np.frombuffer(b"(1700000000.000000) can0 000#0000000000000000\n", np.uint8)
    text = np.tile(line, (n, 1))
    i = np.arange(n, dtype=np.int64)
    us = 1_700_000_000_000_000 + i * 500
    sec, frac = us // 1_000_000, us % 1_000_000
    hexd = np.frombuffer(b"0123456789ABCDEF", np.uint8)
    for k in range(10):
        text[:, 10 - k] = 48 + (sec // 10**k) % 10
    for k in range(6):
        text[:, 17 - k] = 48 + (frac // 10**k) % 10
    fid = 0x100 + i % MESSAGES
    for k in range(3):
        text[:, 27 - k] = hexd[(fid >> (4 * k)) & 0xF]
    data = (i * 2654435761) & 0xFFFFFFFFFFFF
    for k in range(16):
        text[:, 44 - k] = hexd[(data >> (4 * k)) & 0xF]
    text.tofile(path)
    return path


def _temps(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if TEMP.match(p.name)) if folder.is_dir() else []


def _writing(folder: Path) -> bool:
    """Some temp file in `folder` holds bytes: a writer is inside a file, not about to start one."""
    for p in _temps(folder):
        try:
            if p.stat().st_size:
                return True
        except FileNotFoundError:  # renamed into place meanwhile
            pass
    return False


def _wait_for_the_fs_clock(past: list[Path], scratch: Path) -> None:
    """Wait until a new file's mtime is later than every mtime of `past`: file-system time moves in ticks
    (a few ms, or seconds on some file systems), and debris from the tick in which a write begins is
    spared by remove_debris' rule."""
    newest = max(p.stat().st_mtime_ns for p in past)
    probe = scratch / ".clock_probe"
    deadline = time.monotonic() + 10
    while True:
        probe.write_bytes(b"")
        later = probe.stat().st_mtime_ns > newest
        probe.unlink()
        if later:
            return
        assert time.monotonic() < deadline, "the file-system clock does not move"
        time.sleep(0.001)


def test_a_decode_killed_mid_write_leaves_no_debris_after_the_next_decode(tmp_path):
    log = _candump_log(tmp_path / "can.log", FRAMES)
    dbc = _dbc(tmp_path / "many.dbc")

    def argv(out: Path) -> list[str]:
        return [N2C, "decode", "--dbc", str(dbc), str(log), "--out", str(out), "--quiet",
                "--chunk-frames", "1"]

    clean, out = tmp_path / "clean", tmp_path / "out"
    subprocess.run(argv(clean), check=True, capture_output=True)
    assert len(list(clean.glob("*.parquet"))) == MESSAGES and not _temps(clean)

    proc = subprocess.Popen(argv(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while not _writing(out):
            assert proc.poll() is None, "the decode ended before it could be killed mid-write"
            assert time.monotonic() < deadline, "no temp file appeared"
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL  # killed, not finished (it had about 2 s of writing left)
    debris = _temps(out)
    assert debris and all(re.fullmatch(r"\.MSG\d+\.parquet\.[a-z0-9_]{8}\.tmp", p.name) for p in debris)
    _wait_for_the_fs_clock(debris, tmp_path)

    subprocess.run(argv(out), check=True, capture_output=True)
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in clean.iterdir())
    for p in clean.iterdir():
        assert (out / p.name).read_bytes() == p.read_bytes(), p.name


# a stage-like process that dies inside the writer: `write` has filled part of the temp and waits on stdin
_BLOCKED = """
import sys
from pathlib import Path
from pipeline.core.atomic import replace_dir_atomic, write_atomic

def fill(tmp):
    (tmp / "part.bin" if tmp.is_dir() else tmp).write_bytes(b"half" * 100_000)
    print("writing", flush=True)
    sys.stdin.read()  # until killed

(write_atomic if sys.argv[1] == "file" else replace_dir_atomic)(Path(sys.argv[2]), fill)
"""


@pytest.mark.parametrize("kind", ["file", "dir"])
def test_a_killed_write_atomic_or_replace_dir_atomic_is_cleaned_by_the_next_write(tmp_path, kind):
    target = tmp_path / "out" / ("report.json" if kind == "file" else "plots")
    target.parent.mkdir()
    old = b"the previous output"
    if kind == "file":
        target.write_bytes(old)
    else:
        target.mkdir()
        (target / "a.png").write_bytes(old)
    procs = []
    for _ in range(2):  # two killed writes: two pieces of debris
        proc = subprocess.Popen([sys.executable, "-c", _BLOCKED, kind, str(target)], cwd=ROOT,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        procs.append(proc)
        try:
            assert proc.stdout.readline() == b"writing\n"
            proc.send_signal(signal.SIGKILL)
        finally:
            proc.kill()
            proc.wait()
            proc.stdin.close()
            proc.stdout.close()
        assert proc.returncode == -signal.SIGKILL
    debris = _temps(target.parent)
    assert len(debris) == 2 and all(p.name.startswith(f".{target.name}.") for p in debris)
    _wait_for_the_fs_clock(debris, tmp_path)
    if kind == "file":  # the output itself is untouched by the killed writes
        assert target.read_bytes() == old
        write_atomic(target, lambda tmp: tmp.write_bytes(b"new"))
        assert target.read_bytes() == b"new"
    else:
        assert [p.name for p in target.iterdir()] == ["a.png"]
        replace_dir_atomic(target, lambda tmp: (tmp / "b.png").write_bytes(b"new"))
        assert [p.name for p in target.iterdir()] == ["b.png"]
    assert [p.name for p in target.parent.iterdir()] == [target.name]


def test_only_older_debris_of_the_same_output_goes_and_only_after_a_successful_write(tmp_path):
    """Debris: `.<name>.<8 random chars><suffix>` last modified before our write began. A temp made during
    our write (a concurrent writer of the same output at work), the temps of other outputs (`a.parquet.x`,
    `b.parquet`) and another suffix stay; a failed write removes nothing."""
    out = tmp_path / "a.parquet"
    hour_ago = time.time() - 3600
    old = [tmp_path / ".a.parquet.k1ll3d_1.tmp", tmp_path / ".a.parquet.abcdefgh.tmp"]
    old[0].write_bytes(b"x")
    old[1].mkdir()  # a killed replace_dir_atomic of the same name
    (old[1] / "f").write_bytes(b"x")
    others = [tmp_path / ".a.parquet.x.abcdefgh.tmp", tmp_path / ".b.parquet.abcdefgh.tmp",
              tmp_path / ".a.parquet.abcdefgh.tmp.mp4", tmp_path / ".a.parquet.abc.tmp"]
    for p in others:
        p.write_bytes(b"x")
    for p in old + others:
        os.utime(p, (hour_ago, hour_ago))

    def broken(tmp: Path) -> None:
        raise RuntimeError("write failed")

    with pytest.raises(RuntimeError):
        write_atomic(out, broken)
    assert all(p.exists() for p in old + others) and not out.exists()

    live = tmp_path / ".a.parquet.l1vewr1t.tmp"

    def write(tmp: Path) -> None:
        live.write_bytes(b"a writer that began after us")
        tmp.write_bytes(b"ours")

    write_atomic(out, write)
    assert out.read_bytes() == b"ours"
    assert not any(p.exists() for p in old)
    assert all(p.exists() for p in [*others, live])

    # move_into_place (the multi-step writers) with a suffix: its own debris goes, `.tmp` debris stays
    tmp = temp_path(tmp_path / "a.parquet", suffix=".tmp.mp4")
    tmp.write_bytes(b"video")
    move_into_place(tmp, out)
    assert not others[2].exists() and all(p.exists() for p in [others[0], others[1], others[3], live])
