"""The tiny-profile repository the end-to-end tests share: built once per `make test` run by `dvc repro`
in a temporary copy of this checkout, even when pytest-xdist runs the e2e files on several workers
(a file lock; the first worker to need it builds it, the others wait for it). Tests that change the
repository work on their own copy (`copy_repo`)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from filelock import FileLock

from pipeline.project.profiles import apply_profile

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _repo_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                         capture_output=True, check=True).stdout.decode()
    return [f for f in out.split("\0") if f and (ROOT / f).is_file()]


def env() -> dict[str, str]:
    """The environment the e2e commands run in: this venv's executables first, no source tracing."""
    e = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    e.pop("N2C_TRACE_SOURCES", None)
    return e


def _build(dst: Path) -> None:
    for f in _repo_files():
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst / f)
    (dst / "dvc.lock").unlink(missing_ok=True)
    apply_profile(dst / "params.yaml", dst / "profiles/tiny.yaml")  # as `make repro PROFILE=tiny` does
    e = {**env(), "N2C_TRACE_SOURCES": str(dst.parent / "sources")}  # stages/_params.py: the code each ran
    subprocess.run(["git", "init", "-q"], cwd=dst, check=True)
    proc = subprocess.run([str(BIN / "dvc"), "repro"], cwd=dst, env=e, capture_output=True, text=True,
                          timeout=900)
    if proc.returncode != 0:
        raise RuntimeError(f"dvc repro failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")


def tiny_repo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The built tiny repository (read-only for the tests: copy it to change it). Its source-file trace
    of every stage process lies beside it in `sources/`."""
    base = tmp_path_factory.getbasetemp()
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base  # one per run, all workers
    home = shared / "e2e-tiny"
    dst, done, failed = home / "n2c", home / "built", home / "failed.txt"
    with FileLock(str(shared / "e2e-tiny.lock")):
        if failed.exists():
            pytest.fail(failed.read_text(), pytrace=False)
        if not done.exists():
            home.mkdir(exist_ok=True)
            try:
                _build(dst)
            except Exception as exc:
                failed.write_text(str(exc))
                raise
            done.touch()
    return dst


def copy_repo(src: Path, dst: Path) -> Path:
    """A copy of a built repo to change (DVC's lock and state files under .dvc/tmp stay behind)."""
    shutil.copytree(src, dst, symlinks=True,
                    ignore=lambda d, names: ["tmp"] if Path(d) == src / ".dvc" and "tmp" in names else [])
    return dst


def run(repo: Path, *cmd: str, check: bool = True, timeout: int = 900) -> subprocess.CompletedProcess:
    """`cmd` in `repo` (a venv executable when there is one of that name); asserts success if `check`."""
    exe = str(BIN / cmd[0]) if (BIN / cmd[0]).exists() else cmd[0]
    proc = subprocess.run([exe, *cmd[1:]], cwd=repo, env=env(), capture_output=True, text=True,
                          timeout=timeout)
    if check:
        assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def files(root: Path, sub: str) -> dict[str, bytes]:
    """Every file under root/sub with its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted((root / sub).rglob("*")) if p.is_file()}


def tree_digest(root: Path) -> dict[str, str]:
    """sha256 of every file under root."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def git_state(repo: Path) -> tuple[str, dict[str, str]]:
    """`git status` plus the bytes of every git-tracked file: what a failed run must leave unchanged."""
    status = run(repo, "git", "status", "--porcelain").stdout
    tracked = run(repo, "git", "ls-files", "-z").stdout.split("\0")
    return status, {f: hashlib.sha256((repo / f).read_bytes()).hexdigest()
                    for f in tracked if f and (repo / f).is_file()}


def commit(repo: Path, message: str) -> None:
    """git add -A and commit as the e2e user."""
    run(repo, "git", "add", "-A")
    run(repo, "git", "-c", "user.email=e2e@n2c", "-c", "user.name=e2e", "commit", "-qm", message)


def sources_trace(repo: Path) -> dict[str, set[str]]:
    """The repo source files each stage script's processes imported during the build."""
    ran: dict[str, set[str]] = {}
    for f in (repo.parent / "sources").glob("*.json"):
        ran.setdefault(f.name.split(".")[0], set()).update(json.loads(f.read_text()))
    return ran
