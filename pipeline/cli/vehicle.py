"""`n2c vehicle check`: a vehicle folder's signal map (vehicle.yaml) against its DBC(s) or export format.

The check itself is library (vehicle.signal_map: load_vehicle, check_vehicle, format_check_report); this
prints its report on stdout and exits 0 when the map is valid, 2 when it has problems.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.cli.common import EXIT_OK, EXIT_USAGE, HELP_FORMAT, examples

EXAMPLES = """
example:
  n2c vehicle check dbc/kia_soul_ev
"""


def add_subparser(sub, add) -> None:
    """The `vehicle` command, on the top-level parser's subparsers (`add` makes a command)."""
    epilog = examples(EXAMPLES)
    p = add("vehicle", "vehicle folders dbc/<vehicle>/: the signal map (vehicle.yaml) and its DBC(s)", epilog)
    vsub = p.add_subparsers(dest="vehicle_command", metavar="ACTION", required=True)
    c = vsub.add_parser("check", help="validate a signal map against its DBC", epilog=epilog,
                        formatter_class=HELP_FORMAT)
    c.add_argument("map", metavar="VEHICLE", help="vehicle folder dbc/<vehicle>/ or its vehicle.yaml")
    c.set_defaults(func=cmd_vehicle_check)


def vehicle_check(path: str | Path) -> int:
    """Load and check a vehicle map, print the report; return 0 when valid, 2 when there are problems."""
    from pipeline.project.vehicle_check import check_vehicle, format_check_report
    from pipeline.vehicle.signal_map import VehicleMapError, load_vehicle

    try:
        vehicle = load_vehicle(path)
    except VehicleMapError as e:
        sys.stdout.write(format_check_report(None, e.problems, path))
        return EXIT_USAGE
    warnings: list[str] = []
    problems = check_vehicle(vehicle, warnings)
    sys.stdout.write(format_check_report(vehicle, problems, path, warnings))
    return EXIT_USAGE if problems else EXIT_OK


def cmd_vehicle_check(args: argparse.Namespace) -> int:
    return vehicle_check(args.map)
