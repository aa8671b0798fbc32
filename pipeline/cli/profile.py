"""`n2c profile apply|list`: parameter profiles (profiles/<name>.yaml merged over the smoke defaults)."""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.cli.common import EXIT_OK, HELP_FORMAT, CliError, examples

EXAMPLES = """
examples:
  n2c profile list            # the profiles in profiles/, * marks the one params.yaml holds
  n2c profile apply paper     # params.yaml <- smoke defaults merged with profiles/paper.yaml (comments kept)
  n2c profile apply tiny      # undoes paper's keys first (from profiles/smoke.yaml): profiles never stack
  n2c profile apply smoke     # back to the default
"""


def add_subparser(sub, add) -> None:
    """The `profile` command, on the top-level parser's subparsers (`add` makes a command)."""
    epilog = examples(EXAMPLES)
    p = add("profile", "parameter profiles (profiles/<name>.yaml over params.yaml)", epilog)
    psub = p.add_subparsers(dest="profile_command", metavar="ACTION", required=True)
    c = psub.add_parser("apply", help="rewrite params.yaml in place (comments kept) as the smoke defaults "
                        "merged with a profile", epilog=epilog, formatter_class=HELP_FORMAT)
    c.add_argument("name", help="profile name, e.g. paper (`n2c profile list` shows them)")
    c.add_argument("--params", default="params.yaml", help="parameter file to rewrite")
    c.add_argument("--profiles", default="profiles", help="directory of profile files")
    c.set_defaults(func=cmd_profile_apply)
    c = psub.add_parser("list", help="the profiles, with their descriptions; * marks the one "
                        "params.yaml holds", epilog=epilog, formatter_class=HELP_FORMAT)
    c.add_argument("--params", default="params.yaml", help="parameter file whose `profile:` is marked")
    c.add_argument("--profiles", default="profiles", help="directory of profile files")
    c.set_defaults(func=cmd_profile_list)


def cmd_profile_apply(args: argparse.Namespace) -> int:
    from pipeline.project.profiles import SMOKE, apply_profile, current_profile

    try:
        was = current_profile(args.params) if Path(args.params).is_file() else SMOKE
        merged = apply_profile(Path(args.params), Path(args.profiles) / f"{args.name}.yaml")
    except (FileNotFoundError, ValueError) as exc:
        raise CliError(str(exc)) from exc
    print(f"{args.params}: profile {merged['profile']} applied over the smoke defaults (was {was}); "
          f"`dvc repro` to rebuild, `n2c profile apply {SMOKE}` to return to the default")
    return EXIT_OK


def cmd_profile_list(args: argparse.Namespace) -> int:
    from pipeline.project.profiles import current_profile, list_profiles

    profiles = list_profiles(args.profiles)
    if not profiles:
        raise CliError(f"{args.profiles}/: no profiles (<name>.yaml)")
    try:
        current = current_profile(args.params) if Path(args.params).is_file() else None
    except (OSError, ValueError) as exc:
        raise CliError(f"{args.params}: {exc}") from exc
    width = max(len(name) for name, _ in profiles)
    for name, description in profiles:
        print(f"{'*' if name == current else ' '} {name:<{width}}  {description}".rstrip())
    return EXIT_OK
