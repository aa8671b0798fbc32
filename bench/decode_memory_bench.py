"""Peak memory of the `decode` stage's library path: decode + CAN quality section, per log size.

For each --frames N: a candump log of about N frames (the KIA Soul EV message mix of bench.decode_bench,
random payloads, so counters jump and checksums fail as in a bad log), written block by block so that
20 M frames need no 20 M-frame table here. Then, each as a whole process (peak RSS = VmHWM, bench/_peak.py):

  one-pass  decode_drive_with_quality(...): what stages/decode.py runs, can_quality.json from running
            statistics that the decode's own chunks are folded into (pipeline.quality.can_stream);
  two-pass  decode_drive(...) then can_quality_drive(...): the earlier stage, which reads the whole log
            again, decodes it again and computes the section from the whole frames table;
  decode-only  decode_drive(...) alone, no quality section (for reference: the decode's own peak).

Prints wall time and peak RSS of each, and whether the two can_quality.json files are byte-identical.
    .venv/bin/python -m bench.decode_memory_bench --frames 1000000 5000000 20000000

2026-12-25, the 2-core machine shared with other work (wall times loose), chunks of 500 k frames:

    frames   one-pass          decode-only       two-pass            one-pass == two-pass
    1 M       6.2 s, 398 MiB    2.4 s, 253 MiB    11.5 s,  641 MiB   True
    5 M      11.4 s, 470 MiB    6.4 s, 311 MiB    45.8 s, 1587 MiB   True
    20 M     31.6 s, 563 MiB   22.7 s, 320 MiB    (not run)

one-pass at 20 M over four runs: 514 to 563 MiB (1.3x to 1.4x the 1 M peak; decode-only 1.3x). Before
(chunks of 5 M frames, the quality section from the t_ns, sizes and payloads of every frame kept to the
end): one-pass 564 / 780 / 1743 MiB, decode-only 212 / 542 / 761 MiB. What still grows with the log is
~44 MB at 20 M frames (each stream's periods, zstd-packed for polars' bit-exact jitter, and the counter
histograms of this log's random counters) and the allocator's slow creep over 40 chunks.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "dbc" / "kia_soul_ev" / "vehicle.yaml"
MODES = ("two-pass", "one-pass", "decode-only")


def generate_log(path: Path, frames: int, *, seed: int = 0, block: int = 1_000_000) -> int:
    """Write a candump -L log of about `frames` frames (decode_bench's streams), `block` frames at a time;
    returns the number written. Frames are time-sorted within a block; the 2 % period jitter lets a few
    frames at block edges arrive earlier than the one before them, as in real logs."""
    import polars as pl

    from bench.decode_bench import log_streams

    rng = np.random.default_rng(seed)
    streams = log_streams()
    total_hz = sum(s[1] for s in streams)
    window_s = block / total_hz
    t0 = 1_700_000_000_000_000_000
    hexchars = np.frombuffer(b"0123456789ABCDEF", dtype="S1")
    written = 0
    with path.open("w") as fh:
        b = 0
        while written < frames:
            lo, hi = b * window_s, (b + 1) * window_s
            parts = []
            for fid, hz, length, ext, bus in streams:
                k = np.arange(int(np.ceil(lo * hz)), int(np.ceil(hi * hz)), dtype=np.int64)
                period = 1e9 / hz
                t = t0 + (k * period + rng.normal(0, period * 0.02, k.size)).astype(np.int64)
                parts.append(pl.DataFrame({"t": t, "bus": bus, "id": f"{fid:08X}" if ext else f"{fid:03X}",
                                           "len": length}))
            df = pl.concat(parts).sort("t", maintain_order=True).head(frames - written)
            n = df.height
            payload = rng.integers(0, 256, size=(n, 8), dtype=np.uint8)
            hexed = np.empty((n, 16), dtype="S1")
            hexed[:, 0::2] = hexchars[payload >> 4]
            hexed[:, 1::2] = hexchars[payload & 15]
            df = df.with_columns(hex=pl.Series(hexed.view("S16").ravel()).cast(pl.String))
            lines = df.select(pl.format(
                "({}.{}) {} {}#{}",
                pl.col("t") // 1_000_000_000,
                ((pl.col("t") % 1_000_000_000) // 1000).cast(pl.String).str.zfill(6),
                "bus", "id", pl.col("hex").str.slice(0, pl.col("len") * 2),
            ))
            fh.write("\n".join(lines.to_series().to_list()) + "\n")
            written += n
            b += 1
    return written


def child(raw: Path, out: Path, mode: str) -> None:
    """The measured process: the decode stage's library calls for one drive (`mode`: one- or two-pass)."""
    from pipeline.ingest.drive import decode_drive
    from pipeline.quality.can_drive import can_quality_drive, decode_drive_with_quality
    from pipeline.vehicle.signal_map import load_vehicle

    vehicle = load_vehicle(VEHICLE)
    if mode == "one-pass":
        decode_drive_with_quality(raw, vehicle, out)
    elif mode == "decode-only":
        decode_drive(raw, vehicle, out)
    else:
        decode_drive(raw, vehicle, out)
        can_quality_drive(raw, vehicle, out)


def main(argv: list[str] | None = None) -> dict:
    """Generate a log per size, run both modes as measured processes, print and return the figures."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, nargs="+", default=[1_000_000, 5_000_000])
    ap.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES[:2]))
    ap.add_argument("--keep", action="store_true", help="keep the generated logs and outputs")
    ap.add_argument("--child", nargs=3, metavar=("RAW", "OUT", "MODE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(Path(args.child[0]), Path(args.child[1]), args.child[2])
        return {}
    from bench.decode_bench import run_measured  # not in the measured child: it imports more than the stage

    work = Path(tempfile.mkdtemp(prefix="n2c-decode-mem-"))
    results: dict = {}
    # a warm-up run fills the compiled-DBC cache, so no measured run is the first to compile the DBC
    cache = {"N2C_CACHE_DIR": str(work / "cache")}
    try:
        (work / "warm").mkdir()
        generate_log(work / "warm" / "can.log", 20_000)
        run_measured("bench.decode_memory_bench", ["--child", str(work / "warm"), str(work / "warm-out"),
                                                   "decode-only"], cache)
        for n_req in args.frames:
            raw = work / f"n{n_req}"
            raw.mkdir()
            n = generate_log(raw / "can.log", n_req)
            size = (raw / "can.log").stat().st_size / 2**20
            print(f"decode memory bench: {n:,} frames, {size:.0f} MiB candump log", flush=True)
            row: dict = {"frames": n, "log_mib": round(size, 1)}
            for mode in args.modes:
                out = work / f"out-{mode}-{n_req}"
                wall, peak = run_measured("bench.decode_memory_bench", ["--child", str(raw), str(out), mode],
                                          cache)
                print(f"  {mode:8} : {wall:7.2f} s  peak {peak:7.0f} MiB", flush=True)
                row[mode] = {"wall_s": round(wall, 2), "peak_mib": round(peak)}
            if set(MODES[:2]) <= set(args.modes):
                same = ((work / f"out-one-pass-{n_req}" / "can_quality.json").read_bytes()
                        == (work / f"out-two-pass-{n_req}" / "can_quality.json").read_bytes())
                print(f"  can_quality.json one-pass == two-pass: {same}", flush=True)
                row["identical"] = same
            results[str(n)] = row
            if not args.keep:
                shutil.rmtree(raw)
                for mode in args.modes:
                    shutil.rmtree(work / f"out-{mode}-{n_req}", ignore_errors=True)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    return results


if __name__ == "__main__":
    res = main()
    if res:
        json.dump(res, sys.stdout, indent=2)
        print()
