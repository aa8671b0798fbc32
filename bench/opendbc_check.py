"""How many DBCs of a folder (commaai/opendbc's opendbc/dbc) n2c loads, and why the others fail.

    .venv/bin/python -m bench.opendbc_check DIR [--warnings] [--json]

Every ``*.dbc`` in DIR is loaded as ``n2c dbc check`` loads it (pipeline.cli.dbc.check_file, i.e.
pipeline.dbc.load_dbc: dialects normalised, strict, else lenient). Prints one line per failure, then
"N of M load" with how many loaded strictly, leniently and with dialect rewrites (and, with --warnings, the
dialect warnings of each file). The compiled-DBC cache is off (N2C_CACHE_DIR=''), so every file is parsed.

opendbc's *_generated.dbc files are made by its generator: from a wheel (``pip download --no-deps opendbc``)
unpacked in W, ``PYTHONPATH=W python -c "from opendbc.dbc.generator.generator import create_all;
create_all('OUT')"`` writes them to OUT, beside a copy of W/opendbc/dbc/*.dbc.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def check_dir(folder: Path) -> list[dict]:
    """`n2c dbc check`'s report of every *.dbc in `folder`, by name."""
    os.environ["N2C_CACHE_DIR"] = ""  # parse each file, not a compiled copy from an earlier run
    from pipeline.cli.dbc import check_file

    return [check_file(str(p)) for p in sorted(folder.glob("*.dbc"))]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", type=Path, help="a folder of DBC files (e.g. opendbc/dbc)")
    ap.add_argument("--warnings", action="store_true", help="print the dialect warnings of each file")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = ap.parse_args(argv)
    if not args.folder.is_dir():
        ap.error(f"{args.folder} is not a folder")
    reports = check_dir(args.folder)
    ok = [r for r in reports if r["ok"]]
    failed = [r for r in reports if not r["ok"]]
    summary = {
        "folder": str(args.folder), "files": len(reports), "loaded": len(ok),
        "strict": sum(1 for r in ok if r["strict"]), "lenient": sum(1 for r in ok if not r["strict"]),
        "dialect_normalised": sum(1 for r in ok if r["dialect_rewrites"]),
        "failed": {Path(r["path"]).name: r["error"] for r in failed},
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return summary
    for r in failed:
        print(f"FAILED {Path(r['path']).name}: {r['error']}")
    if args.warnings:
        for r in ok:
            for w in (w for w in r["warnings"] if w["text"].startswith("DBC dialect:")):
                print(f"{Path(r['path']).name}: {w['line']}: {w['text']}")
    print(f"{len(ok)} of {len(reports)} load ({summary['strict']} strict, {summary['lenient']} lenient, "
          f"{summary['dialect_normalised']} with dialect rewrites)")
    return summary


if __name__ == "__main__":
    sys.exit(0 if not main()["failed"] else 1)
