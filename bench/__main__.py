"""`make bench`: run every benchmark, print the figures, and save them to bench/results.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from bench import (
    controller_bench,
    dataset_bench,
    decode_bench,
    dvc_scale_bench,
    fleet_bench,
    rosbag_bench,
    sim_bench,
    startup_bench,
    timeline_bench,
    train_bench,
    train_parallel_bench,
)


def main() -> int:
    results = {
        "stage_startup": startup_bench.main([]),
        "decode": decode_bench.main(sys.argv[1:] or ["--repeat", "3"]),
        "dataset": dataset_bench.main(),
        "timeline": timeline_bench.main([]),
        "simulate": sim_bench.main(),
        "controller": controller_bench.main([]),
        "rosbag": rosbag_bench.main([]),
        "train": train_bench.main([]),
        "train_parallel": train_parallel_bench.main([]),
        "fleet": fleet_bench.main([]),
        "dvc_scale": dvc_scale_bench.main(["--drives", "20", "200"]),  # 1,000: by hand, it takes an hour
    }
    out = Path(__file__).with_name("results.json")
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"results -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
