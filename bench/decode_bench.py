"""Decode benchmark: the peer (python-can LogReader -> cantools -> Parquet) against `n2c decode`.

Both run as whole processes on the same generated candump log (a realistic KIA Soul EV message mix at
the rates the testbed sends them, plus background traffic on unknown IDs). Prints frames/s of each,
the ratio, peak memory (max RSS of each process), and checks that the outputs are bit-exact. Then the
candump reader alone, in this process: lines/s of n2c's read_candump_log against python-can's
CanutilsLogReader on the same first lines of that log (best of --repeat each, ratio printed).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cantools
import numpy as np
import polars as pl

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "kia_soul_ev" / "kia_soul_ev.dbc"

# Background traffic on IDs the DBC does not know: (id, Hz, bytes).
BACKGROUND = [(0x18F, 100.0, 8), (0x316, 50.0, 8), (0x545, 10.0, 8), (0x7DF, 1.0, 8)]


def log_streams() -> list[tuple[int, float, int, bool, str]]:
    """(id, Hz, bytes, extended, bus) of every stream a generated log carries: each message the DBC gives a
    cycle time (GenMsgCycleTime), at that rate, on its N2cBus, plus the background traffic."""
    db = cantools.database.load_file(DBC)
    streams = [(m.frame_id, 1000.0 / m.cycle_time, m.length, m.is_extended_frame,
                m.dbc.attributes["N2cBus"].value if m.dbc and "N2cBus" in m.dbc.attributes else "can0")
               for m in db.messages if m.cycle_time]
    return streams + [(i, hz, n, False, "can0") for i, hz, n in BACKGROUND]


def generate_log(path: Path, frames: int, seed: int = 0) -> int:
    """Write a candump -L log of about `frames` frames; returns the exact number written."""
    rng = np.random.default_rng(seed)
    streams = log_streams()
    total_hz = sum(s[1] for s in streams)
    duration_s = frames / total_hz
    t0 = 1_700_000_000_000_000_000
    t_parts, id_parts, len_parts, ext_parts, bus_parts = [], [], [], [], []
    for fid, hz, length, ext, bus in streams:
        n = int(duration_s * hz)
        period = 1e9 / hz
        t = t0 + (np.arange(n) * period + rng.normal(0, period * 0.02, n)).astype(np.int64)
        t_parts.append(t)
        id_parts.append(np.full(n, fid, np.uint32))
        len_parts.append(np.full(n, length, np.int64))
        ext_parts.append(np.full(n, ext))
        bus_parts.append(np.full(n, bus))
    t = np.concatenate(t_parts)
    order = np.argsort(t, kind="stable")
    t, ids = t[order], np.concatenate(id_parts)[order]
    lens, ext, bus = (np.concatenate(len_parts)[order], np.concatenate(ext_parts)[order],
                      np.concatenate(bus_parts)[order])
    maxlen = int(lens.max())
    payload = rng.integers(0, 256, size=(len(t), maxlen), dtype=np.uint8)
    hexchars = np.frombuffer(b"0123456789ABCDEF", dtype="S1")
    hexed = np.empty((len(t), 2 * maxlen), dtype="S1")
    hexed[:, 0::2] = hexchars[payload >> 4]
    hexed[:, 1::2] = hexchars[payload & 15]
    rows = hexed.view(f"S{2 * maxlen}").ravel().astype(str)
    df = pl.DataFrame({
        "t": t, "bus": bus, "id": ids, "ext": ext, "len": lens, "hex": rows,
    }).with_columns(
        line=pl.format(
            "({}.{}) {} {}#{}",
            pl.col("t") // 1_000_000_000,
            ((pl.col("t") % 1_000_000_000) // 1000).cast(pl.String).str.zfill(6),
            pl.col("bus"),
            pl.when(pl.col("ext"))
            .then(pl.col("id").map_elements(lambda i: f"{i:08X}", return_dtype=pl.String))
            .otherwise(pl.col("id").map_elements(lambda i: f"{i:03X}", return_dtype=pl.String)),
            pl.col("hex").str.slice(0, pl.col("len") * 2),
        )
    )
    path.write_text("\n".join(df["line"].to_list()) + "\n")
    return len(df)


def run_measured(module: str, args: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """Run `python -m module args` as a whole process; return (wall seconds, peak RSS in MiB)."""
    cmd = [sys.executable, str(Path(__file__).with_name("_peak.py")), module, *args]
    start = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT,
                          env=None if env is None else os.environ | env)
    wall = time.perf_counter() - start
    err = proc.stderr.decode()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{err}")
    peak = [int(line.split()[1]) for line in err.splitlines() if line.startswith("PEAK_KB ")]
    return wall, (peak[-1] / 1024 if peak else float("nan"))


def compare(peer_dir: Path, ours_dir: Path) -> tuple[int, int]:
    """Compare every message and signal value; returns (values compared, mismatches)."""
    compared = mismatches = 0
    for pf in sorted(peer_dir.glob("*.parquet")):
        peer = pl.read_parquet(pf)
        ours = pl.read_parquet(ours_dir / pf.name)
        assert len(peer) == len(ours), f"{pf.name}: {len(peer)} peer rows vs {len(ours)} ours"
        dt = np.abs(peer["t_ns"].to_numpy() - ours["t_ns"].to_numpy())
        # The peer goes through python-can's float seconds: ~0.2 us of float64 resolution at 1.7e9 s.
        mismatches += int((dt > 1000).sum())
        for c in peer.columns:
            if c in ("t_ns", "bus"):
                continue
            a = peer[c].cast(pl.Float64).to_numpy()
            b = ours[c].cast(pl.Float64).to_numpy()
            same = (a == b) | (np.isnan(a) & np.isnan(b))
            compared += len(a)
            mismatches += int((~same).sum())
    return compared, mismatches


def reader_only(log: Path, lines: int, repeat: int) -> dict:
    """Lines/s of the candump reader alone (no DBC, no files) against python-can's reader, same lines."""
    import can

    from pipeline.frames.candump import read_candump_log

    text = b"".join(log.open("rb").readlines()[:lines])
    part = log.with_name("reader_part.log")
    part.write_bytes(text)
    n = text.count(b"\n")
    read_candump_log(text[:100_000])  # warm-up (imports, first allocations)
    ours, peer = [], []
    for _ in range(max(1, repeat)):
        t = time.perf_counter()
        df, _ = read_candump_log(text)
        ours.append(time.perf_counter() - t)
        t = time.perf_counter()
        got = sum(1 for _ in can.CanutilsLogReader(str(part)))
        peer.append(time.perf_counter() - t)
        assert df.height == got == n, (df.height, got, n)
    t_ours, t_peer = min(ours), min(peer)
    print(f"  reader only: {n:,} lines: n2c read_candump_log {n / t_ours:12,.0f} lines/s, python-can "
          f"CanutilsLogReader {n / t_peer:10,.0f} lines/s: {t_peer / t_ours:.1f}x the peer", flush=True)
    return {"reader_lines": n, "reader_n2c_lines_per_s": round(n / t_ours),
            "reader_peer_lines_per_s": round(n / t_peer),
            "reader_ratio": round(t_peer / t_ours, 1)}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=2_000_000)
    ap.add_argument("--keep", action="store_true", help="keep the generated log and outputs")
    ap.add_argument("--repeat", type=int, default=1, metavar="N",
                    help="run both N times, alternating, and report each one's best (the machine is shared)")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="n2c-bench-"))
    log = work / "kia.log"
    n = generate_log(log, args.frames)
    size_mb = log.stat().st_size / 2**20
    print(f"decode bench: {n:,} frames, {size_mb:.0f} MiB candump log ({work})", flush=True)
    n2c = ["decode", "--quiet", "--dbc", str(DBC), str(log), "--out", str(work / "ours")]
    peer = [str(log), str(DBC), str(work / "peer")]
    # n2c's compiled-DBC cache starts empty: the first run parses the DBC with cantools, later ones do not
    cache = {"N2C_CACHE_DIR": str(work / "cache")}
    t_cold, _ = run_measured("pipeline.cli", n2c, cache)
    print(f"  n2c decode : {t_cold:7.2f} s  {n / t_cold:12,.0f} frames/s  "
          "(first run: DBC not yet in the cache)",
          flush=True)
    ours_runs, peer_runs = [], []
    for _ in range(max(1, args.repeat)):
        t_ours, m_ours = run_measured("pipeline.cli", n2c, cache)
        ours_runs.append(t_ours)
        print(f"  n2c decode : {t_ours:7.2f} s  {n / t_ours:12,.0f} frames/s  peak {m_ours:7.0f} MiB",
              flush=True)
        t_peer, m_peer = run_measured("bench.peer_decode", peer)
        peer_runs.append(t_peer)
        print(f"  peer       : {t_peer:7.2f} s  {n / t_peer:12,.0f} frames/s  peak {m_peer:7.0f} MiB",
              flush=True)
    t_ours, t_peer = min(ours_runs), min(peer_runs)
    compared, bad = compare(work / "peer", work / "ours")
    ratio = t_peer / t_ours
    if len(ours_runs) > 1:
        print(f"  best of {len(ours_runs)}  : n2c {t_ours:.2f} s, peer {t_peer:.2f} s")
    print(f"  ratio      : {ratio:.1f}x the peer (whole process; {t_peer / t_cold:.1f}x for the first, "
          f"uncached run); {compared:,} values compared, {bad} mismatches")
    result = {"frames": n, "log_mib": round(size_mb, 1), "n2c_s": round(t_ours, 3),
              "peer_s": round(t_peer, 3),
              "n2c_first_run_s": round(t_cold, 3), "ratio_first_run": round(t_peer / t_cold, 1),
              "n2c_runs_s": [round(t, 3) for t in ours_runs], "peer_runs_s": [round(t, 3) for t in peer_runs],
              "n2c_fps": round(n / t_ours), "peer_fps": round(n / t_peer), "ratio": round(ratio, 1),
              "n2c_peak_mib": round(m_ours), "peer_peak_mib": round(m_peer), "values_compared": compared,
              "mismatches": bad}
    result |= reader_only(log, min(n, 200_000), args.repeat)
    if not args.keep:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return result


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
