"""`n2c udacity export`: the ROS 1 bags of one Udacity drive -> the udacity-driving-reader bagdump layout
(steering.csv ... interpolated.csv, left/ center/ right/ JPEGs), read with `rosbags`, no ROS install
(pipeline.rosbag_udacity)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.cli.common import EXIT_OK, CliError, examples, fmt_int, progress

EXAMPLES = """
examples:
  n2c udacity export data/raw/udacity/HMB_1/ --out /tmp/HMB_1      # every *.bag of the folder, merged
  n2c udacity export part1.bag part2.bag --out out/ --stamp receive --workers 4
  n2c udacity export drive/ --out out/ --topic steering=/dbw/steering_report --camera center_camera=/cam/c
"""


def add_subparser(sub, add) -> None:
    """The `udacity` command and its `export` action, on the top-level parser's subparsers."""
    p = add("udacity", "Udacity ROS 1 bags: export the udacity-driving-reader CSV + JPEG layout",
            examples(EXAMPLES))
    acts = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    e = acts.add_parser("export", help="bags of one drive -> the bagdump layout in DIR",
                        description="bags of one drive (files, or folders of *.bag) merged in time order -> "
                        "the bagdump layout in DIR, built beside it and moved into place",
                        epilog=examples(EXAMPLES), formatter_class=argparse.RawDescriptionHelpFormatter)
    e.add_argument("inputs", nargs="+", metavar="BAG_OR_DIR", help=".bag files or folders of them")
    e.add_argument("--out", required=True, metavar="DIR", help="the export folder")
    e.add_argument("--stamp", choices=("header", "receive"), default="header",
                   help="timestamp column: message header stamp (as bagdump) or bag receive time")
    e.add_argument("--topic", action="append", default=[], metavar="STREAM=TOPIC",
                   help="topic of a stream (steering, throttle, brake, gear, imu, gps); repeatable")
    e.add_argument("--camera", action="append", default=[], metavar="CAMERA=TOPIC",
                   help="topic of a camera (left_camera, center_camera, right_camera); repeatable")
    e.add_argument("--workers", type=int, default=None, metavar="N", help="image-decoding threads")
    e.add_argument("--overwrite", action="store_true", help="replace DIR if it exists and is not empty")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=cmd_export)


def _pairs(items: list[str], what: str) -> dict[str, str]:
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep or not k or not v:
            raise CliError(f"--{what} {it!r}: expected NAME=TOPIC")
        out[k] = v
    return out


def cmd_export(args: argparse.Namespace) -> int:
    from pipeline.rosbag_udacity import BagOptions, RosbagFormatError, export_udacity_bags

    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not args.overwrite:
        raise CliError(f"{out}: exists and is not an empty folder; pass --overwrite to replace it")
    p: dict = {"stamp": args.stamp, "topics": _pairs(args.topic, "topic"),
               "camera_topics": _pairs(args.camera, "camera")}
    if args.workers is not None:
        p["workers"] = args.workers
    try:
        opts = BagOptions.from_params(p)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    bar = None

    def total(n: int) -> None:
        nonlocal bar
        bar = progress(n, "messages", enabled=not args.quiet)

    def step(n: int = 1) -> None:
        if bar is not None:
            bar.update(n)

    try:
        s = export_udacity_bags(args.inputs, out, opts, progress=step, on_total=total)
    except (RosbagFormatError, OSError) as exc:
        raise CliError(str(exc)) from exc
    finally:
        if bar is not None:
            bar.close()
    rows = ", ".join(f"{f} {fmt_int(n)}" for f, n in s["rows"].items())
    print(f"{len(s['bags'])} bag(s), {fmt_int(s['messages'])} messages ({s['stamp']} stamps): {rows}")
    if s["undecodable"]:
        first = s["undecodable_images"][0]
        print(f"warning: {s['undecodable']} image(s) failed to decode (kept in camera.csv with width/height "
              f"0; first: {first['file']}: {first['reason']})", file=sys.stderr)
    print(f"-> {out}/")
    return EXIT_OK
