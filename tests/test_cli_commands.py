"""Every `n2c` command once through pipeline.cli.main, on small inputs in tmp_path; the command tree itself.

One module per command (pipeline/cli/<command>.py): each command runs here at least once, its user errors
are one line `n2c <command>: error: <message>` on stderr with exit 2, every parser of the tree (commands
and their actions) has an epilog of examples, `--help` of each exits 0, the package docstring names exactly
the commands there are, and importing the command modules loads no heavy library.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest

import pipeline.cli
from pipeline.cli import EXIT_OK, EXIT_USAGE, CliError, build_parser, main

ROOT = Path(__file__).resolve().parents[1]
KIA_DIR = ROOT / "dbc" / "kia_soul_ev"
COMMANDS = ["decode", "inspect", "query", "profile", "vehicle", "dataset", "drive", "dbc", "models", "report",
            "score", "udacity", "fleet"]
MODULES = ["common", "decode", "inspect", "query", "profile", "vehicle", "dataset", "dbc", "models", "report",
           "score", "udacity", "fleet"]
T0 = 1_700_000_000.0
N = 50

DBC = """VERSION ""

NS_ :

BS_:

BU_: ECU

BO_ 256 SPEED: 8 ECU
 SG_ speed : 0|16@1+ (0.01,0) [0|655.35] "m/s" Vector__XXX

BO_ 512 STEER: 2 ECU
 SG_ angle : 0|16@1- (0.1,0) [-3276.8|3276.7] "deg" Vector__XXX
"""


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture
def dbc(tmp_path) -> Path:
    p = tmp_path / "tiny.dbc"
    p.write_text(DBC)
    return p


@pytest.fixture
def log(tmp_path) -> Path:
    """A candump -L log: N SPEED frames and N STEER frames on can0, interleaved, 1 ms apart."""
    lines = []
    for i in range(N):
        lines.append(f"({T0 + 2 * i * 1e-3:.6f}) can0 100#{i:02X}01000000000000\n")
        lines.append(f"({T0 + (2 * i + 1) * 1e-3:.6f}) can0 200#{(256 - i) % 256:02X}FF\n")
    p = tmp_path / "can.log"
    p.write_text("".join(lines))
    return p


# ---------------------------------------------------------------------------------------------- commands


def test_decode(tmp_path, capsys, dbc, log):
    out_dir = tmp_path / "out"
    rc, out, err = _run(capsys, "decode", "--quiet", "--dbc", str(dbc), str(log), "--out", str(out_dir))
    assert rc == 0 and err == f"note: {log}: format detected: candump\n"
    assert out.startswith(f"frames read {2 * N}, decoded {2 * N} into 2 message(s), unknown IDs 0")
    assert out.rstrip().endswith(f"-> {out_dir}/")
    speed = pl.read_parquet(out_dir / "SPEED.parquet")
    assert speed["speed"].to_list() == pytest.approx([(i | 0x100) * 0.01 for i in range(N)])
    assert (out_dir / "STEER.parquet").is_file()


def test_decode_of_a_missing_input_is_one_error_line(tmp_path, capsys, dbc):
    missing = tmp_path / "nope.log"
    rc, out, err = _run(capsys, "decode", "--dbc", str(dbc), str(missing), "--out", str(tmp_path / "o"))
    assert (rc, out) == (2, "")
    assert err == f"n2c decode: error: {missing}: no such file\n"


def test_inspect(capsys, dbc, log):
    rc, out, err = _run(capsys, "inspect", str(log), "--dbc", str(dbc))
    assert rc == 0 and err == f"note: {log}: format detected: candump\n"
    assert "SPEED" in out and "STEER" in out
    assert f"\n{2 * N} frames on 1 bus(es), 2 IDs, " in out


@pytest.fixture
def data_root(tmp_path) -> Path:
    """data/timeline/<dataset>/drive=<d>/part.parquet for two datasets."""
    root = tmp_path / "data"
    for ds, drive, n in (("a", "000", 4), ("b", "000", 3)):
        d = root / "timeline" / ds / f"drive={drive}"
        d.mkdir(parents=True)
        pl.DataFrame({"t_ns": list(range(n)), "speed_mps": [float(i) for i in range(n)]}).write_parquet(
            d / "part.parquet"
        )
    return root


def test_query(capsys, data_root):
    sql = "SELECT dataset, count(*) AS n FROM timeline GROUP BY dataset ORDER BY dataset"
    rc, out, err = _run(capsys, "query", sql, "--format", "csv", "--root", str(data_root))
    assert (rc, err) == (0, "")
    assert out == "dataset,n\na,4\nb,3\n"
    rc, out, err = _run(capsys, "query", "--schema", "--root", str(data_root))
    assert (rc, out) == (0, "timeline: dataset, drive, t_ns, speed_mps\n")


def test_query_errors_follow_the_convention(tmp_path, capsys, data_root):
    rc, out, err = _run(capsys, "query", "SELECT * FROM nope", "--root", str(data_root))
    assert (rc, out) == (2, "")
    assert err == "n2c query: error: no table nope in the timeline views (tables: timeline)\n"
    rc, _, err = _run(capsys, "query", "SELECT 1", "--format", "parquet", "--root", str(data_root))
    assert rc == 2 and err == "n2c query: error: --format parquet needs --out FILE\n"


def test_profile_list_and_apply(tmp_path, capsys):
    profiles = tmp_path / "profiles"
    profiles.mkdir()
    (profiles / "smoke.yaml").write_text("# The default.\nframes:\n  width: 200\n")
    (profiles / "big.yaml").write_text("# Big images.\nframes:\n  width: 999\n")
    params = tmp_path / "params.yaml"
    params.write_text("profile: smoke\nframes:\n  width: 200  # pixels\n")
    rc, out, _ = _run(capsys, "profile", "list", "--params", str(params), "--profiles", str(profiles))
    assert (rc, out) == (0, "  big    Big images.\n* smoke  The default.\n")
    rc, out, _ = _run(capsys, "profile", "apply", "big", "--params", str(params), "--profiles", str(profiles))
    assert rc == 0 and out.startswith(f"{params}: profile big applied over the smoke defaults (was smoke)")
    assert "width: 999  # pixels" in params.read_text()
    rc, _, err = _run(capsys, "profile", "list", "--params", str(params),
                      "--profiles", str(tmp_path / "none"))
    assert rc == 2 and err == f"n2c profile: error: {tmp_path / 'none'}/: no profiles (<name>.yaml)\n"


def test_vehicle_check(tmp_path, capsys):
    rc, out, err = _run(capsys, "vehicle", "check", str(KIA_DIR))
    assert (rc, err) == (0, "")
    assert out.startswith(f"n2c vehicle check: {KIA_DIR}\n") and out.rstrip().endswith(
        "OK: the map is consistent with its DBC(s)."
    )
    bad = tmp_path / "vehicle.yaml"
    bad.write_text("- not a mapping\n")
    rc, out, _ = _run(capsys, "vehicle", "check", str(bad))
    assert rc == 2 and "FAILED" in out



def test_dataset_list(project, capsys):
    rc, out, err = _run(capsys, "dataset", "list")
    assert (rc, err) == (0, "")
    lines = out.splitlines()
    assert lines[0].split() == ["dataset", "vehicle", "source", "drives", "raw"]
    assert any(line.startswith("kia ") and "(simulated)" in line for line in lines[1:])


def test_drive_add_errors_change_nothing(project, capsys, log):
    before = (project / "params.yaml").read_text()
    rc, out, err = _run(capsys, "drive", "add", "kai", str(log), "--no-dvc")
    assert (rc, out) == (2, "")
    assert (err.startswith("n2c drive: error: unknown dataset 'kai'; did you mean 'kia'")
            and err.count("\n") == 1)
    rc, _, err = _run(capsys, "drive", "add", "kia", str(log), "--no-dvc")
    assert rc == 2 and err.startswith("n2c drive: error: dataset 'kia' is the simulator's")
    assert (project / "params.yaml").read_text() == before and not (project / "data").exists()


def test_dbc_check_and_show(capsys, dbc):
    rc, out, err = _run(capsys, "dbc", "check", str(dbc))
    assert (rc, err) == (0, "")
    assert out.splitlines() == [f"{dbc}: OK: 2 messages, 2 signals, strict",
                                "1 file(s): 1 loaded (1 strict, 0 lenient), 0 failed"]
    rc, out, err = _run(capsys, "dbc", "show", str(dbc))
    assert (rc, err) == (0, "")
    assert out.splitlines()[0] == f"{dbc}: 2 messages, 2 signals, strict"
    assert [line.split()[0] for line in out.splitlines()[1:]] == ["ID", "0x100", "0x200"]
    rc, out, err = _run(capsys, "dbc", "show", str(dbc), "0x200")
    assert rc == 0 and out.startswith("STEER: id 0x200 (standard), 2 bytes")
    rc, out, err = _run(capsys, "dbc", "show", str(dbc), "SPEEED")
    assert (rc, out) == (2, "")
    assert err == "n2c dbc: error: no message 'SPEEED' in the DBC (did you mean SPEED?)\n"


def test_dbc_check_of_a_missing_file_ends_with_one_error_line(tmp_path, capsys, dbc):
    missing = tmp_path / "nope.dbc"
    rc, out, err = _run(capsys, "dbc", "check", str(dbc), str(missing))
    assert rc == 2 and out.splitlines()[-1] == "2 file(s): 1 loaded (1 strict, 0 lenient), 1 failed"
    assert err == f"n2c dbc: error: 1 of 2 file(s) cannot be loaded: DBC file '{missing}' not found\n"


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.startswith("n2c ")


def test_no_command_prints_the_help_and_exits_2(capsys):
    assert main([]) == 2
    out = capsys.readouterr().out
    assert out.startswith("usage: n2c ") and all(f"    {c} " in out for c in COMMANDS)


# ------------------------------------------------------------------------------------------ command tree


def _tree(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(argv path, parser) of every parser under the top level: commands and their actions."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield (*path, name), child
                yield from _tree(child, (*path, name))


TREE = [" ".join(p) for p, _ in _tree(build_parser())]


def test_the_tree_has_the_commands_and_their_actions():
    top = [p for p in TREE if " " not in p]
    assert top == COMMANDS
    assert {"profile apply", "profile list", "vehicle check", "dataset add", "dataset list", "dataset sync",
            "drive add", "dbc check", "dbc show", "models list", "models show", "report show",
            "report diff", "udacity export", "udacity bags", "fleet repro", "fleet plan", "fleet status"} == {
        p for p in TREE if " " in p}


@pytest.mark.parametrize("command", TREE)
def test_help_of_each_command_exits_0_with_examples(capsys, command):
    parsers = dict((" ".join(p), c) for p, c in _tree(build_parser()))
    assert "example" in (parsers[command].epilog or "")
    with pytest.raises(SystemExit) as exit_:
        main([*command.split(), "--help"])
    out = capsys.readouterr().out
    assert exit_.value.code == 0
    assert out.startswith(f"usage: n2c {command} ") and "\nexample" in out


def test_the_package_docstring_lists_exactly_the_commands():
    listed = [line.split()[0] for line in pipeline.cli.__doc__.splitlines()
              if line.startswith("  ") and "pipeline/cli/" in line]
    assert listed == COMMANDS


def test_each_command_module_adds_its_parser_and_imports_nothing_heavy():
    import importlib

    for name in MODULES[1:]:
        mod = importlib.import_module(f"pipeline.cli.{name}")
        assert callable(getattr(mod, "add_subparser", None) or getattr(mod, "add_subparsers", None)), name
    code = ("import sys, importlib\n"
            f"for m in {MODULES!r}: importlib.import_module('pipeline.cli.' + m)\n"
            "from pipeline.cli import build_parser\nbuild_parser()\n"
            "print(sorted(m for m in ('numpy', 'pyarrow', 'polars', 'cantools', 'duckdb', 'tqdm', 'yaml') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"



def test_the_package_keeps_its_public_names():
    from pipeline.cli import common

    assert (EXIT_OK, EXIT_USAGE) == (0, 2) and CliError is common.CliError
    assert pipeline.cli.main is main
