"""`n2c udacity export`: the ROS 1 bags of one Udacity drive -> the udacity-driving-reader bagdump layout
(steering.csv ... interpolated.csv, left/ center/ right/ JPEGs), read with `rosbags`, no ROS install
(pipeline.udacity.rosbag_read). `n2c udacity bags`: the reverse, an export -> Udacity-style bags
(pipeline.udacity.rosbag_write), e.g. to feed the stages bags made from the simulator's drives."""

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
  n2c udacity bags data/sim/udacity/train_01 --out /tmp/bags/train_01 --split-s 30   # export -> 30 s bags
"""
BAGS_EXAMPLES = """
examples:
  n2c udacity bags data/sim/udacity/train_01 --out /tmp/bags/train_01 --split-s 30   # train_01_000.bag ...
  n2c udacity bags data/sim/udacity/test_01 --out /tmp/bags/raw --raw --size 640x480  # raw rgb8 images
  n2c udacity export /tmp/bags/train_01 --out /tmp/train_01   # and back: the same CSV values and JPEGs
"""


def add_subparser(sub, add) -> None:
    """The `udacity` command and its `export` and `bags` actions, on the top-level parser's subparsers."""
    p = add("udacity", "Udacity ROS 1 bags: export the udacity-driving-reader CSV + JPEG layout, or write "
            "bags from it",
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
    b = acts.add_parser("bags", help="an export (bagdump layout) -> Udacity-style ROS 1 bags in DIR",
                        description="an export folder (steering.csv ... camera.csv, center/*.jpg) -> the "
                        "dbw_mkz + camera ROS 1 bags it would come from, split by time; `n2c udacity export` "
                        "of them gives the same CSV values and JPEGs back",
                        epilog=examples(BAGS_EXAMPLES), formatter_class=argparse.RawDescriptionHelpFormatter)
    b.add_argument("export_dir", metavar="EXPORT_DIR", help="the export folder")
    b.add_argument("--out", required=True, metavar="DIR", help="the folder of bags (<name>_000.bag, ...)")
    b.add_argument("--split-s", type=float, default=None, metavar="S",
                   help="seconds of recording per bag (default: one bag <name>.bag)")
    b.add_argument("--raw", action="store_true",
                   help="raw sensor_msgs/Image rgb8 on /<camera>/image_color instead of the JPEGs")
    b.add_argument("--size", default=None, metavar="WxH", help="resize the images to W x H pixels")
    b.add_argument("--name", default=None, help="bag name stem (default: the export folder's name)")
    b.add_argument("--overwrite", action="store_true", help="replace DIR if it exists and is not empty")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=cmd_bags)


def _pairs(items: list[str], what: str) -> dict[str, str]:
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep or not k or not v:
            raise CliError(f"--{what} {it!r}: expected NAME=TOPIC")
        out[k] = v
    return out


def cmd_export(args: argparse.Namespace) -> int:
    from pipeline.udacity.rosbag_read import BagOptions, RosbagFormatError, export_udacity_bags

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


def _size(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    w, sep, h = text.lower().partition("x")
    if not sep or not w.isdigit() or not h.isdigit() or int(w) < 1 or int(h) < 1:
        raise CliError(f"--size {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 640x480")
    return int(w), int(h)


def cmd_bags(args: argparse.Namespace) -> int:
    from pipeline.udacity.export import UdacityFormatError
    from pipeline.udacity.rosbag_write import write_udacity_bags

    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not args.overwrite:
        raise CliError(f"{out}: exists and is not an empty folder; pass --overwrite to replace it")
    if args.split_s is not None and not args.split_s > 0:
        raise CliError(f"--split-s {args.split_s:g}: must be a positive number of seconds")
    size = _size(args.size)
    bar = None
    count = 0

    def total(n: int) -> None:
        nonlocal bar, count
        count = n
        bar = progress(n, "messages", enabled=not args.quiet)

    def step(n: int = 1) -> None:
        if bar is not None:
            bar.update(n)

    try:
        bags = write_udacity_bags(args.export_dir, out, split_s=args.split_s, raw_images=args.raw,
                                  image_size=size, name=args.name, progress=step, on_total=total)
    except (UdacityFormatError, OSError) as exc:
        raise CliError(str(exc)) from exc
    finally:
        if bar is not None:
            bar.close()
    mib = sum(b.stat().st_size for b in bags) / 2**20
    kind = "raw rgb8" if args.raw else "JPEG"
    print(f"{len(bags)} bag(s), {fmt_int(count)} messages, {mib:,.1f} MiB ({kind} images): "
          f"{', '.join(b.name for b in bags)}")
    print(f"-> {out}/")
    return EXIT_OK
