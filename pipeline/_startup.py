"""Start-up cost control for n2c's own processes (the CLI, the DVC stages).

python-can imports asammdf at import time just to offer MF4 (and asammdf pulls in pandas and sympy):
about 0.5 s before the first frame is read. `preload_can_without_mf4()` imports python-can and cantools
with asammdf hidden, so a process that reads no MF4 file does not pay for it; `mf4_module()` restores
python-can's MF4 support on demand. Library users who import `pipeline` are not affected.
"""

from __future__ import annotations

import importlib
import sys
from types import ModuleType


def preload_can_without_mf4() -> None:
    """Import python-can and cantools with asammdf hidden (no-op if either is already imported)."""
    if "can" in sys.modules or "asammdf" in sys.modules:
        return
    sys.modules["asammdf"] = None  # type: ignore[assignment]  # makes `import asammdf` raise ImportError
    try:
        import can  # noqa: F401
        import cantools  # noqa: F401
    finally:
        if "asammdf" in sys.modules and sys.modules["asammdf"] is None:
            del sys.modules["asammdf"]


def mf4_module() -> ModuleType:
    """python-can's MF4 module with asammdf loaded if it is installed (reloaded after a preload)."""
    import can.io.mf4 as mf4

    if getattr(mf4, "asammdf", None) is None:
        try:
            import asammdf  # noqa: F401
        except ImportError:
            return mf4
        mf4 = importlib.reload(mf4)
    return mf4
