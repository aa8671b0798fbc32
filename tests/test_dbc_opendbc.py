"""A real opendbc folder (opendbc/dbc with its *_generated.dbc files), where N2C_OPENDBC_DIR names one.

Skipped otherwise: no opendbc file is part of this repository, and tests reach no network. The synthetic
snippets of tests/test_dbc_dialects.py test every construct without it; here the last four files that
n2c could not load (issue 20) must load with their warnings and decode like hand-corrected copies, and
every DBC of the folder must load. bench/opendbc_check.py says how to make such a folder from opendbc's
wheel (its generator writes the *_generated.dbc files).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import cantools
import pytest

from pipeline.dbc import DbcError, load_dbc
from tests.test_dbc_dialects import assert_decodes_like

_ENV = "N2C_OPENDBC_DIR"


def _folder() -> Path:
    env = os.environ.get(_ENV)
    if not env:
        pytest.skip(f"{_ENV} is not set (a folder of opendbc's DBCs)")
    folder = Path(env)
    if not folder.is_dir():
        pytest.skip(f"{_ENV}={env} is not a folder")
    return folder


def _file(name: str) -> Path:
    p = _folder() / name
    if not p.is_file():
        pytest.skip(f"{p} not present (run opendbc's generator for the *_generated.dbc files)")
    return p


def _chrysler_ram(text: str) -> str:
    for old, new in [('_stellantis_common.dbc"\n', '_stellantis_common.dbc";\n'),
                     ("(.25,-500)", "(0.25,-500)"),
                     ('1 "TEMPORARY" 0 "NONE"\n', '1 "TEMPORARY" 0 "NONE";\n')]:
        assert old in text, old
        text = text.replace(old, new)
    return text


def _toyota_radar(text: str) -> str:
    for target in ["Front target", "Front target ahead", "Left target", "Right target", "Left target ahead",
                   "Right target ahead"]:
        old = f'CM_ "{target}"\n'
        assert text.count(old) == 1, old
        text = text.replace(old, f'CM_ "{target}";\n')
    return text


def _toyota_ref(text: str) -> str:
    """Each id above 29 bits (all 0x40000000 | byte << 16 | 11-bit id here) -> its low 11 bits."""
    def low_bits(m: re.Match[str]) -> str:
        fid = int(m.group(1))
        assert fid & ~0x40FF07FF == 0 and fid & 0x40000000, hex(fid)
        return f"BO_ {fid & 0x7FF} "

    out, n = re.subn(r"(?m)^BO_ (\d{10}) ", low_bits, text)
    assert n == 32 and "BO_ 1593 BDB1F01_14:" in out  # 0x40140639 -> 0x639
    return out


# name -> (hand correction, warning fragments with their lines)
CASES = {
    "chrysler_ram_dt_generated.dbc": (_chrysler_ram, [
        "line 5: DBC dialect: CM_ statement without its closing ';'",
        "lines 22, 23: DBC dialect: number written without its leading zero",
        "line 184: DBC dialect: VAL_ statement without its closing ';'"]),
    "chrysler_ram_hd_generated.dbc": (_chrysler_ram, [
        "line 5: DBC dialect: CM_ statement without its closing ';'",
        "lines 22, 23: DBC dialect: number written without its leading zero",
        "line 184: DBC dialect: VAL_ statement without its closing ';'"]),
    "toyota_radar_dsu_tssp.dbc": (_toyota_radar, [
        "lines 138, 147, 156, 166, 176, 186: DBC dialect: CM_ statement without its closing ';'"]),
    "toyota_2017_ref_pt.dbc": (_toyota_ref, [
        "line 387: DBC dialect: message BDB1F01_14: id above 29 bits: 1075054137 (0x40140639 = 0x40000000 | "
        "0x14 << 16 | 0x639) read as the standard id 1593 (0x639)"]),
}
_COUNT = {"chrysler_ram_dt_generated.dbc": 3, "chrysler_ram_hd_generated.dbc": 3,
          "toyota_radar_dsu_tssp.dbc": 1, "toyota_2017_ref_pt.dbc": 32}


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_last_four_load_and_decode_like_corrected_copies(name: str) -> None:
    p = _file(name)
    correct, fragments = CASES[name]
    text = p.read_text(encoding="utf-8")
    with pytest.raises(Exception):  # noqa: B017 - the premise: cantools refuses the file as it is
        cantools.database.load_file(p, strict=False)
    ws = load_dbc(p).warnings
    assert len(ws) == _COUNT[name], ws
    for frag in fragments:
        assert any(w.startswith(f"{p}: {frag}") for w in ws), (frag, ws)
    assert_decodes_like(p, correct(text), n=8)


def test_every_dbc_of_the_folder_loads() -> None:
    files = sorted(_folder().glob("*.dbc"))
    if not files:
        pytest.skip(f"no *.dbc in {_folder()}")
    failed = {}
    for p in files:
        try:
            load_dbc(p)
        except DbcError as e:
            failed[p.name] = str(e)
    assert not failed, f"{len(files) - len(failed)} of {len(files)} load: {failed}"
