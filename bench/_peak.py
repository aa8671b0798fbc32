"""Run a module as __main__ and print this process's peak resident memory (VmHWM) to stderr at exit.

VmHWM belongs to the process's address space after exec, so, unlike ru_maxrss, it does not include
the memory of the (large) benchmark parent that forked us.
"""

import atexit
import runpy
import sys


def _report() -> None:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                print(f"PEAK_KB {line.split()[1]}", file=sys.stderr)


atexit.register(_report)
sys.path[0] = ""  # the working directory (the repo root), as with `python -m`
sys.argv = sys.argv[1:]
runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
