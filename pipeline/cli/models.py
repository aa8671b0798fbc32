"""`n2c models list|show`: the trained model files (models/<dataset>/<model>.pt) and what they hold."""

from __future__ import annotations

import argparse
import json

from pipeline.cli.common import EXIT_OK, HELP_FORMAT, CliError, examples

EXAMPLES = """
examples:
  n2c models list                     # every model: parameters, epochs, validation and test loss, time
  n2c models list --format markdown   # the README's models table
  n2c models show models/kia/lstm5-huber.pt   # its config, params, norm statistics, drives, history
"""


def add_subparser(sub, add) -> None:
    """The `models` command, on the top-level parser's subparsers (`add` makes a command)."""
    epilog = examples(EXAMPLES)
    p = add("models", "trained models (models/<dataset>/<model>.pt): list them, show one", epilog)
    msub = p.add_subparsers(dest="models_command", metavar="ACTION", required=True)
    c = msub.add_parser("list", help="one row per model file", epilog=epilog, formatter_class=HELP_FORMAT)
    c.add_argument("--root", default="models", help="models directory (default models)")
    c.add_argument("--predictions", default="data/predictions",
                   help="predictions root for the test_rmse column (default data/predictions)")
    c.add_argument("--logs", default="data/logs/train",
                   help="training logs for the train_time_s column (default data/logs/train)")
    c.add_argument("--format", choices=("table", "markdown", "json"), default="table")
    c.set_defaults(func=cmd_models_list)
    c = msub.add_parser("show", help="what a model file holds (no weights)", epilog=epilog,
                        formatter_class=HELP_FORMAT)
    c.add_argument("path", help="a model file (.pt)")
    c.set_defaults(func=cmd_models_show)


def cmd_models_list(args: argparse.Namespace) -> int:
    from pipeline.report.models_table import format_rows, model_rows

    try:
        print(format_rows(model_rows(args.root, args.predictions, args.logs), args.format))
    except (FileNotFoundError, ValueError) as exc:
        raise CliError(str(exc)) from exc
    return EXIT_OK


def cmd_models_show(args: argparse.Namespace) -> int:
    from pipeline.models import count_parameters, load

    try:
        m = load(args.path)
    except (FileNotFoundError, ValueError) as exc:
        raise CliError(str(exc)) from exc
    print(json.dumps({"path": str(args.path), "net": m.name, "config": m.config,
                      "parameters": count_parameters(m.module), "meta": m.meta}, indent=2, default=str))
    return EXIT_OK
