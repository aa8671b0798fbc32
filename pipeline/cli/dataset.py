"""`n2c dataset add|list|sync` and `n2c drive add`: a user's own vehicle and drives in one command each.

The editing of params.yaml (datasets, drives, the `dvc_foreach` lists kept in step) is library:
project.dataset_edit. Its DatasetError is a user error (one line, exit 2), printed by pipeline.cli.main.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.cli.common import EXIT_OK, HELP_FORMAT, examples

EXAMPLES = {
    "dataset": """
examples:
  n2c dataset add mycar --vehicle dbc/mycar              # a dataset of candump logs (can.log per drive)
  n2c dataset add rav4 --vehicle dbc/rav4 --source asc  # ... of Vector ASC logs (can.asc)
  n2c dataset list
  n2c dataset sync     # after editing `datasets` in params.yaml by hand
""",
    "drive": (
        """
examples:
  n2c drive add mycar ~/drives/2026-05-01_a ~/drives/2026-05-02_b"""
        """   # directories with can.log (+ video, gnss.csv)
  n2c drive add mycar ~/logs/candump-2026-05-03.log --name test_01    # a single log file
"""
    ),
}


def add_subparsers(sub, add) -> None:
    """The `dataset` and `drive` commands, on the top-level parser's subparsers (`add` makes a command)."""
    from pipeline.project.dataset_config import SOURCES

    epilog = examples(EXAMPLES["dataset"])
    p = add("dataset", "datasets in params.yaml: add one for a vehicle of yours, list them, "
            "resync the stage loops", epilog)
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    c = dsub.add_parser("add", help="declare a dataset (vehicle folder + source kind)", epilog=epilog,
                        formatter_class=HELP_FORMAT)
    c.add_argument("name", help="dataset name (letters, digits, _): data/<layer>/<name>/")
    c.add_argument("--vehicle", required=True, metavar="DIR",
                   help="vehicle folder dbc/<vehicle>/ (vehicle.yaml + DBCs)")
    c.add_argument("--source", default="candump", choices=list(SOURCES),
                   help="what each drive holds (default candump)")
    c.add_argument("--test-drives", nargs="+", default=None, metavar="PATTERN",
                   help="drive ids or patterns held out for testing (default test_*)")
    c.add_argument("--vision", action="store_true",
                   help="also train the image models (its drives have a front camera, front.mp4)")
    c.set_defaults(func=cmd_dataset_add)
    c = dsub.add_parser("list", help="the datasets, their vehicle, source and drive count", epilog=epilog,
                        formatter_class=HELP_FORMAT)
    c.set_defaults(func=cmd_dataset_list)
    c = dsub.add_parser("sync", help="rewrite params.yaml's dvc_foreach from its datasets", epilog=epilog,
                        formatter_class=HELP_FORMAT)
    c.set_defaults(func=cmd_dataset_sync)
    for c in dsub.choices.values():
        c.add_argument("--params", default="params.yaml", help="parameter file (default params.yaml)")

    epilog = examples(EXAMPLES["drive"])
    p = add("drive", "drives of a dataset: bring them into data/raw/<dataset>/, dvc add them, list them",
            epilog)
    dsub = p.add_subparsers(dest="drive_command", metavar="ACTION", required=True)
    c = dsub.add_parser("add", help="copy (or --link) drives in, `dvc add` them, list them in params.yaml",
                        epilog=epilog, formatter_class=HELP_FORMAT)
    c.add_argument("dataset", help="a dataset of params.yaml (n2c dataset list)")
    c.add_argument("paths", nargs="+", metavar="PATH",
                   help="a drive directory (can.log, front.mp4, ...) or one log file")
    c.add_argument("--name",
                   help="drive name (default: the directory name, or the file name without extension)")
    c.add_argument("--link", action="store_true",
                   help="hard-link the files instead of copying (same file system)")
    c.add_argument("--no-dvc", action="store_true", help="do not run `dvc add` (track the drive yourself)")
    c.add_argument("--params", default="params.yaml", help="parameter file (default params.yaml)")
    c.set_defaults(func=cmd_drive_add)


def cmd_dataset_add(args: argparse.Namespace) -> int:
    from pipeline.project.dataset_edit import dataset_add

    dataset_add(Path(args.params), args.name, vehicle=args.vehicle, source=args.source,
                test_drives=args.test_drives, vision=args.vision)
    print(f"{args.params}: dataset {args.name} added (vehicle {args.vehicle}, source {args.source}"
          f"{', with the image models' if args.vision else ''}); "
          f"next: n2c drive add {args.name} PATH...")
    return EXIT_OK


def cmd_dataset_list(args: argparse.Namespace) -> int:
    import yaml

    from pipeline.project.dataset_config import dataset_specs

    specs = dataset_specs(yaml.safe_load(Path(args.params).read_text()))
    rows = [("dataset", "vehicle", "source", "drives", "raw")]
    rows += [(s.name, s.vehicle, s.source, str(len(s.drives)),
              s.raw + ("/  (simulated)" if s.simulated else "/")) for s in specs.values()]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r[:4], widths, strict=True)) + "  " + r[4])
    return EXIT_OK


def cmd_dataset_sync(args: argparse.Namespace) -> int:
    from pipeline.project.dataset_config import derive_foreach
    from pipeline.project.dataset_edit import load_params, sync_foreach
    from pipeline.project.params_file import save_roundtrip, to_plain

    doc = load_params(Path(args.params))
    changed = sync_foreach(doc)
    if changed:
        save_roundtrip(doc, Path(args.params))
    print(f"{args.params}: dvc_foreach {'updated' if changed else 'already in step'} "
          f"({sum(len(v) for k, v in derive_foreach(to_plain(doc)).items() if k != 'datasets')} drive(s))")
    return EXIT_OK


def cmd_drive_add(args: argparse.Namespace) -> int:
    from pipeline.project.dataset_config import RAW_ROOT
    from pipeline.project.dataset_edit import drive_add

    names = drive_add(Path(args.params), args.dataset, [Path(p) for p in args.paths], name=args.name,
                      link=args.link, dvc=not args.no_dvc)
    tracked = " ".join(f"{RAW_ROOT}/{args.dataset}/{n}.dvc" for n in names)
    print(f"{args.params}: dataset {args.dataset} now lists {', '.join(names)}; next: "
          f"git add {args.params} {tracked} {RAW_ROOT}/{args.dataset}/.gitignore && dvc repro")
    return EXIT_OK
