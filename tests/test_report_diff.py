"""pipeline.report.diff and `n2c report diff|show`, in a temporary git repository: two commits of a metrics
file that differ in one cell, the working tree, an added table, and the one-line errors."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from pipeline.cli import main
from pipeline.report.diff import WORKSPACE, ReportDiffError, diff_metrics

T1 = {"lstm5.human.rmse.mean": 0.05, "lstm5.human.mae.mean": 0.03, "zero.human.rmse.mean": 0.3}


def _git(repo: Path, *args: str) -> str:
    env = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t", "GIT_CONFIG_GLOBAL": "/dev/null", "GIT_CONFIG_NOSYSTEM": "1",
           "PATH": "/usr/bin:/bin:/usr/local/bin"}
    return subprocess.run(["git", *args], cwd=repo, env=env, check=True, capture_output=True,
                          text=True).stdout.strip()


def _write(repo: Path, name: str, metrics: dict) -> None:
    d = repo / "reports" / "metrics"
    d.mkdir(parents=True, exist_ok=True)
    (d / f"{name}.json").write_text(json.dumps(metrics, indent=2))


@pytest.fixture
def repo(tmp_path, monkeypatch) -> Path:
    """Two commits: `first` with table1, then HEAD with lstm5.human.rmse.mean 0.05 -> 0.04."""
    r = tmp_path / "repo"
    r.mkdir()
    _git(r, "init", "-q", "-b", "main")
    _write(r, "table1", T1)
    _git(r, "add", ".")
    _git(r, "commit", "-q", "-m", "first")
    _git(r, "tag", "first")
    _write(r, "table1", {**T1, "lstm5.human.rmse.mean": 0.04})
    _git(r, "commit", "-q", "-am", "second")
    monkeypatch.chdir(r)
    return r


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_the_diff_has_exactly_the_changed_cell(repo):
    d = diff_metrics("first", "HEAD")
    assert [(t.name, t.status, t.n_cells, t.n_changed) for t in d.tables] == [("table1", "changed", 3, 1)]
    (cell,) = d.tables[0].cells
    assert (cell.key, cell.a, cell.b) == ("lstm5.human.rmse.mean", 0.05, 0.04)
    assert cell.change == pytest.approx(-0.01) and cell.relative == pytest.approx(-0.2)
    sha = _git(repo, "rev-parse", "HEAD~1")
    assert diff_metrics(sha, "main", all_cells=True).tables[0].cells[1].changed is False
    assert len(diff_metrics(sha, "main", all_cells=True).tables[0].cells) == 3


def test_terminal_and_markdown(repo, capsys):
    rc, out, err = _run(capsys, "report", "diff", "HEAD~1", "HEAD")
    assert (rc, err) == (0, "")
    assert out.splitlines() == [
        "A = HEAD~1, B = HEAD (reports/metrics/)",
        "table1: 1 of 3 cells changed",
        "  cell                      A     B  change  relative",
        "  lstm5.human.rmse.mean  0.05  0.04   -0.01      -20%",
    ]
    rc, out, _ = _run(capsys, "report", "diff", "HEAD~1", "HEAD", "--format", "markdown")
    assert rc == 0 and out.splitlines()[1:] == [
        "",
        "### table1: 1 of 3 cells changed",
        "",
        "| cell | A | B | change | relative |",
        "|---|---:|---:|---:|---:|",
        "| `lstm5.human.rmse.mean` | 0.05 | 0.04 | -0.01 | -20% |",
    ]
    rc, out, _ = _run(capsys, "report", "diff", "HEAD", "HEAD", "--all")
    assert rc == 0 and out.splitlines()[1] == "table1: unchanged (3 cells)" and len(out.splitlines()) == 6


def test_workspace_and_an_added_table(repo, capsys):
    _write(repo, "table1", {**T1, "lstm5.human.rmse.mean": 0.04, "zero.human.rmse.mean": 0.33})
    _write(repo, "noise", {"kia.lstm5.huber.sigma_0.5.rmse.mean": 0.06})
    d = diff_metrics("HEAD", WORKSPACE)
    assert [(t.name, t.status) for t in d.tables] == [("noise", "added"), ("table1", "changed")]
    assert [(c.key, c.a, c.b) for c in d.tables[1].cells] == [("zero.human.rmse.mean", 0.3, 0.33)]
    rc, out, _ = _run(capsys, "report", "diff", "HEAD", "workspace", "--table", "noise")
    assert rc == 0 and out.splitlines()[1:] == ["noise: added in workspace (1 cells)"]
    rc, out, _ = _run(capsys, "report", "diff", "workspace", "HEAD", "--table", "noise", "--all")
    assert out.splitlines()[1] == "noise: removed in HEAD (1 cells at workspace)"
    assert out.splitlines()[3].split() == ["kia.lstm5.huber.sigma_0.5.rmse.mean", "0.06", "–", "–", "–"]


@pytest.mark.parametrize(("argv", "message"), [
    (["nope", "HEAD"], "unknown revision 'nope' (a commit, branch or tag, or `workspace`)"),
    (["HEAD", "HEAD", "--table", "tableX"], "no table 'tableX' at HEAD or HEAD (tables: table1)"),
])
def test_errors_are_one_line(repo, capsys, argv, message):
    rc, out, err = _run(capsys, "report", "diff", *argv)
    assert (rc, out, err) == (2, "", f"n2c report: error: {message}\n")


def test_not_a_git_repository(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))
    rc, out, err = _run(capsys, "report", "diff", "HEAD", "workspace")
    assert (rc, out) == (2, "")
    assert err == (f"n2c report: error: {tmp_path.resolve()}: not a git repository "
                   "(a revision other than `workspace` needs git)\n")
    with pytest.raises(ReportDiffError):
        diff_metrics("HEAD", "HEAD")


def test_report_show(repo, capsys):
    rc, out, err = _run(capsys, "report", "show", "table1")
    assert (rc, err) == (0, "")
    lines = out.splitlines()
    assert lines[0].startswith("Table I: ") and lines[3].split()[:3] == ["LSTM-5", "0.04", "0.03"]
    rc, out, _ = _run(capsys, "report", "show", "table2", "--format", "markdown")
    assert rc == 0 and "not computed yet (reports/metrics/table2.json is missing)" in out
    rc, _, err = _run(capsys, "report", "show", "nope")
    assert rc == 2 and err.startswith("n2c report: error: no table 'nope': no spec and no ") and err.count(
        "\n") == 1


def test_float_noise_under_rtol_is_not_a_change():
    from pipeline.report.diff import CellDiff

    assert not CellDiff("k", 1.0, 1.0 + 1e-9, 1e-6).changed
    assert CellDiff("k", 1.0, 1.0 + 1e-9, 0.0).changed
    assert CellDiff("k", 1.0, 1.01, 1e-6).changed
    assert CellDiff("k", None, 1.0, 1e-6).changed
