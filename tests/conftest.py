"""Suite-wide test settings: the compiled-DBC cache (pipeline.dbc.cache) lives in a per-run temporary
directory, never in the user's ~/.cache; subprocesses the tests start inherit it through the environment."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

_CACHE = tempfile.mkdtemp(prefix="n2c-test-cache-")
os.environ["N2C_CACHE_DIR"] = _CACHE
atexit.register(shutil.rmtree, _CACHE, True)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def project(tmp_path, monkeypatch) -> Path:
    """A scratch project: params.yaml (the repository's, comments and all) and the vehicle folders."""
    shutil.copy2(ROOT / "params.yaml", tmp_path / "params.yaml")
    shutil.copytree(ROOT / "dbc", tmp_path / "dbc")
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture
def one_torch_thread():
    """Tiny per-step tensors: one intra-op torch thread (as a real-time controller runs) keeps such tests
    fast; the count is restored afterwards."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# The end-to-end files share one tiny `dvc repro` build (tests/e2e_repo.py). With `make test`'s two
# workers (--dist loadfile --no-loadscope-reorder, files handed out in this order) one worker starts
# the build with the longest file that needs it while the other works through the unit tests, then
# takes the other e2e files.
_E2E_ORDER = {"test_e2e_diff.py": 0, "test_e2e_user.py": 2, "test_e2e_repro.py": 3}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    items.sort(key=lambda item: _E2E_ORDER.get(item.path.name, 1))
