"""`make bench`: run every benchmark and print the figures (and save them to bench/results.json)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from bench import decode_bench


def main() -> int:
    results = {"decode": decode_bench.main(sys.argv[1:])}
    out = Path(__file__).with_name("results.json")
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"results -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
