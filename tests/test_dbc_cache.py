"""The compiled-DBC cache: a DBC loaded a second time comes from the cache and decodes exactly as cantools
would (the fresh load is the reference, itself tested against cantools elsewhere); any change to the file
misses; bad entries are misses, never code; a cached decode process does not import cantools."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipeline.dbc import cache, decode_frames, load_dbc

ROOT = Path(__file__).resolve().parents[1]
KIA = ROOT / "dbc" / "kia_soul_ev" / "kia_soul_ev.dbc"

# strict cantools rejects the overlapping signals; the lenient load keeps going with a warning
LENIENT = """VERSION ""
BS_:
BU_: ECU
BO_ 256 OVERLAP: 8 ECU
 SG_ a : 0|16@1+ (0.5,0) [0|0] "m/s" ECU
 SG_ b : 8|16@1- (1,-3) [0|0] "" ECU
BO_ 257 PLAIN: 2 ECU
 SG_ c : 7|12@0+ (1,0) [0|0] "" ECU
VAL_ 257 c 0 "off" 1 "on" ;
"""


@pytest.fixture()
def cache_dir(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("N2C_CACHE_DIR", str(d))
    return d / "dbc"


def _frames(dbc, n: int = 400, seed: int = 0) -> pl.DataFrame:
    rng = np.random.default_rng(seed)
    msgs = dbc.messages
    pick = rng.integers(0, len(msgs), n)
    return pl.DataFrame({
        "t_ns": np.arange(n, dtype=np.int64) * 1000,
        "bus": ["can0"] * n,
        "id": np.array([msgs[k].frame_id for k in pick], np.uint32),
        "extended": [msgs[k].is_extended_frame for k in pick],
        "data": [bytes(rng.integers(0, 256, 8, dtype=np.uint8)) for _ in range(n)],
    })


@pytest.mark.parametrize("lenient", [False, True])
def test_second_load_comes_from_the_cache_and_decodes_the_same(cache_dir, tmp_path, lenient):
    path = KIA
    if lenient:
        path = tmp_path / "lenient.dbc"
        path.write_text(LENIENT)
    fresh = load_dbc(path)
    assert fresh.database is not None and len(list(cache_dir.glob("*.pickle"))) == 1
    cached = load_dbc(path)
    assert cached.database is None, "the second load should not parse the DBC"
    assert (cached.strict, cached.warnings, cached.sha256) == (fresh.strict, fresh.warnings, fresh.sha256)
    assert cached.strict is not lenient and (any("strict=False" in w for w in cached.warnings) is lenient)
    assert [(m.name, m.frame_id, m.is_extended_frame) for m in cached.messages] == \
        [(m.name, m.frame_id, m.is_extended_frame) for m in fresh.messages]
    assert [m.plan().describe() for m in cached.messages] == [m.plan().describe() for m in fresh.messages]
    frames = _frames(fresh)
    a, b = decode_frames(frames, fresh), decode_frames(frames, cached)
    assert sorted(a.tables) == sorted(b.tables) and a.decoded_frames == b.decoded_frames > 0
    for name in a.tables:
        assert a.tables[name].equals(b.tables[name], null_equal=True), name
    # the cantools Database is still there on demand, parsed the same way
    assert cached.database is None
    assert [m.name for m in cached.db.messages] == [m.name for m in fresh.db.messages]


def test_key_changes_with_contents_path_and_encoding():
    raw = KIA.read_bytes()
    k = cache.cache_key(raw, "dbc/a.dbc", "utf-8")
    assert k == cache.cache_key(raw, "dbc/a.dbc", "utf-8")
    assert k != cache.cache_key(raw + b"\n", "dbc/a.dbc", "utf-8")
    assert k != cache.cache_key(raw, "dbc/b.dbc", "utf-8")
    assert k != cache.cache_key(raw, "dbc/a.dbc", "cp1252")


def test_an_edited_dbc_misses_and_a_stale_database_is_refused(cache_dir, tmp_path):
    path = tmp_path / "x.dbc"
    path.write_text(LENIENT)
    load_dbc(path)
    cached = load_dbc(path)
    path.write_text(LENIENT.replace("0.5,0", "0.25,0"))
    with pytest.raises(ValueError, match="changed since it was loaded"):
        cached.db  # noqa: B018 - the lazy parse checks the file is still the one that was loaded
    edited = load_dbc(path)
    assert edited.database is not None, "an edited file must be parsed again"
    assert edited.messages[0].plan().signals[0].scale == 0.25
    assert len(list(cache_dir.glob("*.pickle"))) == 2


class _Evil:
    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_bad_entries_are_misses_and_never_run_code(cache_dir, tmp_path):
    path = tmp_path / "x.dbc"
    path.write_text(LENIENT)
    load_dbc(path)
    (entry,) = cache_dir.glob("*.pickle")
    entry.write_bytes(b"not a pickle")
    again = load_dbc(path)
    assert again.database is not None and again.messages[0].name == "OVERLAP"
    evil = _Evil()
    evil.marker = tmp_path / "pwned"
    entry.write_bytes(pickle.dumps(evil))
    assert cache.load(entry.stem) is None and not evil.marker.exists()
    assert load_dbc(path).database is not None


def test_empty_cache_dir_turns_the_cache_off(tmp_path, monkeypatch):
    monkeypatch.setenv("N2C_CACHE_DIR", "")
    assert cache.cache_dir() is None and cache.cache_key(b"x", "a.dbc", None) is None
    load_dbc(KIA)
    assert load_dbc(KIA).database is not None
    monkeypatch.setenv("N2C_CACHE_DIR", str(tmp_path / "ro"))
    (tmp_path / "ro").write_text("a file where the directory would go")
    assert load_dbc(KIA).database is not None  # an unwritable cache is skipped, not an error


def test_decode_with_a_cached_dbc_imports_no_cantools(cache_dir, tmp_path):
    """`n2c decode` with a known DBC: no cantools import, the same files byte for byte as the first run."""
    log = tmp_path / "k.log"
    log.write_text("".join(f"({1.7e9 + i * 1e-3:.6f}) can0 2B0#{i % 256:02X}{(7 * i) % 256:02X}00000700\n"
                           for i in range(200)))
    code = """
import sys
from pipeline.cli import main
assert main(["decode", "--quiet", "--dbc", sys.argv[1], sys.argv[2], "--out", sys.argv[3]]) == 0
print("cantools" in sys.modules)
"""
    runs = []
    for out in ("first", "second"):
        r = subprocess.run([sys.executable, "-c", code, str(KIA), str(log), str(tmp_path / out)],
                           capture_output=True, text=True, cwd=ROOT)  # inherits N2C_CACHE_DIR
        assert r.returncode == 0, r.stderr
        runs.append(r.stdout.split()[-1])
    assert runs == ["True", "False"]
    first = sorted(p.name for p in (tmp_path / "first").iterdir())
    assert first and first == sorted(p.name for p in (tmp_path / "second").iterdir())
    for name in first:
        assert (tmp_path / "first" / name).read_bytes() == (tmp_path / "second" / name).read_bytes(), name


def test_unreadable_sources_turn_the_cache_off(cache_dir, monkeypatch):
    """An install without .py sources cannot fingerprint plan code: nothing is cached, loads still work."""
    monkeypatch.setattr(cache, "_code_fingerprint", None)
    monkeypatch.setattr(cache.Path, "read_bytes", lambda self: (_ for _ in ()).throw(OSError("no source")))
    assert cache.cache_key(b"x", "a.dbc", None) is None
    monkeypatch.undo()
    monkeypatch.setenv("N2C_CACHE_DIR", str(cache_dir.parent))
    monkeypatch.setattr(cache, "_fingerprint", lambda: None)
    assert load_dbc(KIA).database is not None and not cache_dir.exists()
