"""The metrics tables of two revisions, cell by cell: what `n2c report diff REV_A REV_B` prints.

A revision is anything git names (HEAD, a branch, a tag, a sha, HEAD~2) or WORKSPACE (`workspace`) for
the files in the working tree. The metrics files (`<metrics_dir>/*.json`, flat objects of numbers keyed by
dotted paths, see pipeline.report.tables) are read at a revision with `git show REV:./<path>`, so the
metrics must be committed to git (DVC metrics with `cache: false` are). diff_metrics returns a MetricsDiff
that the command formats; a table in only one revision is reported as added or removed. A user error
(unknown revision, not a git repository, no such table) is a ReportDiffError with a one-line message.
"""

from __future__ import annotations

import math
import os
import subprocess
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["WORKSPACE", "CellDiff", "MetricsDiff", "ReportDiffError", "TableDiff", "diff_metrics",
           "read_metrics_at"]

WORKSPACE = "workspace"
DEFAULT_RTOL = 1e-6  # relative change below which a cell counts as unchanged (`--rtol 0`: exact)


class ReportDiffError(ValueError):
    """A user error of the diff (unknown revision, not a git repository, unknown table): one line."""


@dataclass(frozen=True)
class CellDiff:
    """One metrics key in both revisions; None where the revision lacks it."""

    key: str
    a: float | None
    b: float | None
    rtol: float = 0.0  # relative differences up to this count as equal (float noise of batched kernels)

    @property
    def change(self) -> float | None:
        """B - A (None unless both are numbers)."""
        if _num(self.a) and _num(self.b):
            return float(self.b) - float(self.a)  # type: ignore[arg-type]
        return None

    @property
    def relative(self) -> float | None:
        """(B - A) / |A| (None when A is 0 or missing)."""
        d = self.change
        if d is None or not self.a:
            return None
        return d / abs(float(self.a))  # type: ignore[arg-type]

    @property
    def changed(self) -> bool:
        """Whether the cell differs (a key in one revision only counts; NaN equals NaN)."""
        a, b = self.a, self.b
        if _num(a) and _num(b) and math.isnan(float(a)) and math.isnan(float(b)):  # type: ignore[arg-type]
            return False
        if self.rtol and _num(a) and _num(b):
            return not math.isclose(float(a), float(b), rel_tol=self.rtol, abs_tol=1e-12)  # type: ignore[arg-type]
        return a != b


@dataclass(frozen=True)
class TableDiff:
    """One metrics file in both revisions. status: "changed", "unchanged", "added" (only in B) or
    "removed" (only in A). cells: the changed cells (every cell where asked for all), in A's key order
    then B's new keys; n_cells: how many keys the two revisions have together."""

    name: str
    status: str
    cells: list[CellDiff]
    n_cells: int
    n_changed: int


@dataclass(frozen=True)
class MetricsDiff:
    """The diff of every (asked-for) table between rev_a and rev_b, tables sorted by name."""

    rev_a: str
    rev_b: str
    metrics_dir: str
    tables: list[TableDiff] = field(default_factory=list)


def _num(v: object) -> bool:
    return isinstance(v, int | float)  # bool included (a 0/1 flag)


def _git(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=False)
    except FileNotFoundError as exc:
        raise ReportDiffError("git is not installed (needed to read metrics at a revision)") from exc


def _check_revision(rev: str, cwd: Path) -> None:
    if _git(["rev-parse", "--is-inside-work-tree"], cwd).returncode != 0:
        raise ReportDiffError(f"{cwd.resolve()}: not a git repository "
                              f"(a revision other than `{WORKSPACE}` needs git)")
    if rev.startswith("-") or _git(["rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"], cwd).returncode:
        raise ReportDiffError(f"unknown revision '{rev}' (a commit, branch or tag, or `{WORKSPACE}`)")


def read_metrics_at(rev: str, metrics_dir: str | Path = "reports/metrics", *, cwd: str | Path = "."
                    ) -> dict[str, dict[str, object]]:
    """{table name: flat metrics} of every `<metrics_dir>/*.json` at a revision (or the working tree)."""
    from pipeline.report.tables import load_metrics, parse_metrics

    cwd = Path(cwd)
    mdir = Path(metrics_dir)
    if rev == WORKSPACE:
        root = mdir if mdir.is_absolute() else cwd / mdir
        try:
            return {p.stem: load_metrics(p) for p in sorted(root.glob("*.json"))}
        except (OSError, ValueError) as exc:
            raise ReportDiffError(str(exc)) from exc
    _check_revision(rev, cwd)
    rel = Path(os.path.relpath(mdir.resolve() if mdir.is_absolute() else cwd.resolve() / mdir, cwd.resolve()))
    ls = _git(["ls-tree", "--name-only", rev, "--", f"{rel.as_posix()}/"], cwd)
    if ls.returncode:
        raise ReportDiffError(f"{rev}: cannot list {rel}/: {ls.stderr.strip().splitlines()[-1:]}")
    out: dict[str, dict[str, object]] = {}
    for name in sorted(ls.stdout.splitlines()):
        if not name.endswith(".json"):
            continue
        shown = _git(["show", f"{rev}:./{name}"], cwd)
        if shown.returncode:
            raise ReportDiffError(f"{rev}:{name}: {shown.stderr.strip()}")
        try:
            out[Path(name).stem] = parse_metrics(shown.stdout, f"{rev}:{name}")
        except ValueError as exc:
            raise ReportDiffError(str(exc)) from exc
    return out


def _table_diff(name: str, a: dict | None, b: dict | None, all_cells: bool, rtol: float) -> TableDiff:
    a_, b_ = a or {}, b or {}
    keys = list(a_) + [k for k in b_ if k not in a_]
    cells = [CellDiff(k, a_.get(k), b_.get(k), rtol) for k in keys]
    n_changed = sum(c.changed for c in cells)
    status = ("added" if a is None else "removed" if b is None else "changed" if n_changed else "unchanged")
    shown = cells if all_cells else [c for c in cells if c.changed]
    return TableDiff(name, status, shown, len(cells), n_changed)


def diff_metrics(rev_a: str, rev_b: str, *, metrics_dir: str | Path = "reports/metrics",
                 tables: Iterable[str] | None = None, all_cells: bool = False, cwd: str | Path = ".",
                 rtol: float = DEFAULT_RTOL) -> MetricsDiff:
    """The tables of rev_a and rev_b side by side; only changed cells unless all_cells; `tables` keeps
    those names (a name in neither revision is a ReportDiffError listing the tables there are). Cells
    within `rtol` (relative) count as unchanged: rerun CPU kernels on other batch shapes move the last
    digits (~1e-9); 0 compares exactly."""
    ma = read_metrics_at(rev_a, metrics_dir, cwd=cwd)
    mb = read_metrics_at(rev_b, metrics_dir, cwd=cwd)
    names = sorted(set(ma) | set(mb))
    if tables:
        wanted = list(dict.fromkeys(tables))
        unknown = [t for t in wanted if t not in names]
        if unknown:
            there = ", ".join(names) or "none"
            raise ReportDiffError(f"no table '{unknown[0]}' at {rev_a} or {rev_b} (tables: {there})")
        names = [n for n in names if n in wanted]
    return MetricsDiff(rev_a, rev_b, str(metrics_dir),
                       [_table_diff(n, ma.get(n), mb.get(n), all_cells, rtol) for n in names])
