"""`n2c score`: RMSE and MAE of a steering prediction in the Udacity challenge 2 CSV layout
(pipeline.evaluate.score); public, private and all frames apart where the truth has a `public` column."""

from __future__ import annotations

import argparse
import json
import sys

from pipeline.cli.common import EXIT_OK, CliError, examples

EXAMPLES = """
examples:
  n2c score --truth CH2_final_evaluation.csv --pred submission.csv   # public, private and all frames
  n2c score --truth truth.csv --pred pred.csv --format markdown
  n2c score --truth truth.csv --pred pred.csv --format json          # one JSON object
"""


def add_subparser(sub, add) -> None:
    """The `score` command, on the top-level parser's subparsers (`add` makes a command)."""
    p = add("score", "RMSE and MAE of a steering prediction (Udacity challenge 2 CSV: "
            "frame_id,steering_angle)", examples(EXAMPLES))
    p.add_argument("--truth", required=True, metavar="CSV",
                   help="the ground truth: frame_id,steering_angle[,public]")
    p.add_argument("--pred", required=True, metavar="CSV", help="the prediction: frame_id,steering_angle")
    p.add_argument("--format", choices=("terminal", "markdown", "json"), default="terminal")
    p.set_defaults(func=cmd_score)


def format_score(result: dict, fmt: str = "terminal") -> str:
    """The score's sets as an aligned table, a Markdown table or one JSON object."""
    if fmt == "json":
        return json.dumps(result) + "\n"
    from pipeline.report.tables import format_number

    head = ["frames", "n", "RMSE", "MAE"]
    rows = [[name, f"{s['n']:,}", format_number(s["rmse"]), format_number(s["mae"])]
            for name, s in result["sets"].items()]
    if fmt == "markdown":
        lines = ["| " + " | ".join(head) + " |", "|---|---:|---:|---:|"]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    lines = ["  ".join(v.ljust(w) if i == 0 else v.rjust(w)
                       for i, (v, w) in enumerate(zip(r, widths, strict=True))) for r in [head, *rows]]
    return "\n".join(lines) + "\n"


def cmd_score(args: argparse.Namespace) -> int:
    from pipeline.evaluate.score import ScoreError, score_steering

    try:
        result = score_steering(args.truth, args.pred)
    except ScoreError as exc:
        raise CliError(str(exc)) from exc
    if result["extra_in_pred"]:
        print(f"note: {args.pred}: {result['extra_in_pred']} frame(s) not in {args.truth}, not scored",
              file=sys.stderr)
    sys.stdout.write(format_score(result, args.format))
    return EXIT_OK
