"""Suite-wide test settings: the compiled-DBC cache (pipeline.dbc.cache) lives in a per-run temporary
directory, never in the user's ~/.cache; subprocesses the tests start inherit it through the environment."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

_CACHE = tempfile.mkdtemp(prefix="n2c-test-cache-")
os.environ["N2C_CACHE_DIR"] = _CACHE
atexit.register(shutil.rmtree, _CACHE, True)
