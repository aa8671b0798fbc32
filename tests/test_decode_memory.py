"""decode@ holds a chunk, not the log: the same bytes whatever the chunk size, and bounded state in between.

* The decode stage's outputs (every Parquet file, decode_report.json, can_quality.json) are the same bytes
  whether the log is decoded in one piece or in chunks of a few hundred frames; the Parquet row groups
  hold ROW_GROUP_ROWS rows each whatever the chunks.
* Structurally (no timing, no RSS): no chunk handed on is larger than chunk_frames plus one text chunk,
  the Parquet writer never holds ROW_GROUP_ROWS rows of a message, and what the quality statistics keep
  between chunks holds no array with an element per frame (the periods, kept per frame, are compressed).
* The running counter, checksum and gap statistics equal the whole-stream computation (can_quality over
  the whole frames table) for a stream made to be hard: repeats, jumps, gaps hiding whole counter wraps,
  short frames, bad checksums, cut into chunks at random places.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest

import pipeline.dbc.write as write
import pipeline.frames.candump as candump
from pipeline.quality.can_drive import CAN_QUALITY, decode_drive_with_quality
from pipeline.quality.can_stream import ChunkedStreams
from pipeline.vehicle.signal_map import load_vehicle

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = load_vehicle(ROOT / "dbc/kia_soul_ev/vehicle.yaml")


@pytest.fixture(scope="module")
def log_drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A drive whose candump log has counter jumps, gaps, short frames, bad checksums and a corrupt line."""
    raw = tmp_path_factory.mktemp("decode-memory") / "raw"
    _write_candump(_frames(5, n=8_000), raw / "can.log")
    lines = (raw / "can.log").read_text().splitlines()
    lines.insert(1_000, "(1600000010.000000) can0 2B0#zz")
    (raw / "can.log").write_text("\n".join(lines) + "\n")
    return raw


def _outputs(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


def test_chunk_size_does_not_change_the_bytes(log_drive: Path, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """One chunk vs chunks of 300 frames (small text chunks, many parts): every output file the same bytes;
    with 700-row row groups, so the chunk and row-group edges fall everywhere against each other."""
    monkeypatch.setattr(write, "ROW_GROUP_ROWS", 700)
    decode_drive_with_quality(log_drive, VEHICLE, tmp_path / "whole", chunk_frames=None)
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 4_096)
    decode_drive_with_quality(log_drive, VEHICLE, tmp_path / "chunked", chunk_frames=300)
    whole, chunked = _outputs(tmp_path / "whole"), _outputs(tmp_path / "chunked")
    assert sorted(whole) == sorted(chunked) and CAN_QUALITY in whole and "SAS11.parquet" in whole
    assert [n for n in whole if whole[n] != chunked[n]] == []
    for name in (n for n in whole if n.endswith(".parquet")):
        meta = pq.read_metadata(tmp_path / "chunked" / name)
        sizes = [meta.row_group(i).num_rows for i in range(meta.num_row_groups)]
        assert sizes[:-1] == [700] * (len(sizes) - 1) and 0 < sizes[-1] <= 700, (name, sizes)
    q = json.loads(whole[CAN_QUALITY])
    assert q["totals"]["counter_jumps"] > 0 and q["totals"]["unparsable_lines"] > 0


def _arrays(obj: Any, seen: set[int] | None = None) -> list[np.ndarray]:
    """Every numpy array reachable from `obj` through attributes, dicts, lists and tuples."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return []
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return [obj]
    if isinstance(obj, dict):
        items = list(obj.values())
    elif isinstance(obj, list | tuple | set):
        items = list(obj)
    elif hasattr(obj, "__dict__") and type(obj).__module__.startswith("pipeline.quality"):
        items = list(vars(obj).values())
    else:
        return []
    return [a for x in items for a in _arrays(x, seen)]


def _frames(seed: int, *, n: int = 6_000, jitter_us: int = 300, jumpy: bool = True, gaps: float = 0.01
            ) -> pl.DataFrame:
    """SAS11 (0x2B0: 4-bit counter, nibble-sum checksum) and WHEEL_SPEEDS (0x4B0, half as many) frames:
    times jittered by up to `jitter_us` µs, gaps (a share `gaps` of the periods) of 0.3 s to 2 s (a 100 Hz
    counter wraps 2 to 12 times in them, with any step), counter repeats and jumps (`jumpy`; else steps
    of one but in the gaps), 3-byte SAS11 frames (no counter), a tenth of the checksums wrong."""
    from pipeline.dbc.rules import checksum_hyundai_nibble_sum

    rng = np.random.default_rng(seed)
    step = rng.choice([1, 1, 1, 1, 1, 1, 0, 2, 5], size=n) if jumpy else np.ones(n, np.int64)
    dt = np.full(n, 10_000_000) + rng.integers(-jitter_us, jitter_us + 1, n) * 1000
    gap = rng.random(n) < gaps
    dt[gap] = rng.integers(300, 2_000, gap.sum()) * 1_000_000
    step[gap] = rng.integers(0, 16, gap.sum())
    t = 1_600_000_000_000_000_000 + np.cumsum(dt)
    counter = np.cumsum(step) % 16
    pay = rng.integers(0, 256, (n, 5), dtype=np.uint8)
    pay[:, 4] = counter.astype(np.uint8)
    pay[:, 4] |= (checksum_hyundai_nibble_sum(pay) << 4).astype(np.uint8)
    wrong = rng.random(n) < 0.1
    pay[wrong, 4] ^= 0x30
    lens = np.where(rng.random(n) < 0.02, 3, 5)
    sas = pl.DataFrame({"t_ns": t, "id": np.full(n, 0x2B0, np.uint32),
                        "data": [bytes(p[:k]) for p, k in zip(pay, lens, strict=True)]})
    m = n // 2
    tw = 1_600_000_000_000_000_000 + np.cumsum(20_000_000 + rng.integers(-jitter_us, jitter_us + 1, m)
                                               * 1000)
    wheels = pl.DataFrame({"t_ns": tw, "id": np.full(m, 0x4B0, np.uint32),
                           "data": [bytes(rng.integers(0, 256, 8, dtype=np.uint8)) for _ in range(m)]})
    return (pl.concat([sas, wheels]).sort("t_ns", maintain_order=True)
            .with_columns(bus=pl.lit("can0"), extended=pl.lit(False), fd=pl.lit(False),
                          dlc=pl.col("data").bin.size().cast(pl.UInt8))
            .select("t_ns", "bus", "id", "extended", "fd", "dlc", "data"))


def _write_candump(frames: pl.DataFrame, path: Path) -> None:
    """A candump -L log of a frames table (µs times)."""
    lines = frames.select(pl.format(
        "({}.{}) {} {}#{}", pl.col("t_ns") // 1_000_000_000,
        ((pl.col("t_ns") % 1_000_000_000) // 1000).cast(pl.String).str.zfill(6), "bus",
        pl.col("id").map_elements(lambda i: f"{i:03X}", return_dtype=pl.String),
        pl.col("data").bin.encode("hex").str.to_uppercase()))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines.to_series().to_list()) + "\n")


def test_streaming_holds_a_chunk_not_the_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A 45,000-frame log of µs-jittered periods (few distinct values, no gaps) in chunks
    of 2,000: chunks handed on hold at most chunk_frames frames plus one text chunk; the writer holds
    fewer than ROW_GROUP_ROWS rows of a message after every chunk; the quality statistics hold no array
    of more than 1,000 elements at any point, the same after the last chunk as after the third, and
    their compressed periods take under 1 byte a frame (an int64 time per frame would take 8)."""
    _write_candump(_frames(7, n=30_000, jitter_us=3, jumpy=False, gaps=0.0), tmp_path / "raw" / "can.log")
    monkeypatch.setattr(write, "ROW_GROUP_ROWS", 1_000)
    monkeypatch.setattr(candump, "_CHUNK_BYTES", 4_096)  # ~90 lines of ~45 bytes per text chunk
    chunk = 2_000
    sizes: list[int] = []
    state: list[int] = []
    held: list[int] = []
    box: dict[str, ChunkedStreams] = {}
    real_add, real_rows = ChunkedStreams.add, write.MessageFiles._write_rows

    def add(self: ChunkedStreams, item: Any) -> None:
        box["s"] = self
        sizes.append(sum(int(p.bounds[-1]) for p in item))
        real_add(self, item)
        state.append(max((a.size for a in _arrays(self._streams)), default=0))

    def write_rows(self: write.MessageFiles, name: str, *, final: bool) -> None:
        real_rows(self, name, final=final)
        held.append(sum(t.num_rows for t in self._pending[name]))

    monkeypatch.setattr(ChunkedStreams, "add", add)
    monkeypatch.setattr(write.MessageFiles, "_write_rows", write_rows)
    decode_drive_with_quality(tmp_path / "raw", VEHICLE, tmp_path / "o", chunk_frames=chunk)
    frames = box["s"].height
    assert frames == 45_000 and len(sizes) >= 20 and sum(sizes) == frames
    assert max(sizes) <= chunk + 4_096 // 20  # a candump line has more than 20 bytes
    assert max(held) < 1_000
    assert max(state) < 1_000 and state[-1] <= state[2] + 100, state
    packed = sum(len(b) for st in box["s"]._streams.values() for b, _, _ in st.periods)
    assert packed < frames


@pytest.mark.parametrize(("seed", "jumpy"), [(1, True), (2, True), (3, False), (4, False)])
def test_running_checks_equal_the_whole_stream(seed: int, jumpy: bool) -> None:
    """can_quality over the whole table (every check over whole columns, the reference) == the running
    statistics fed the same table cut into 7 to 1500-frame pieces at random places. Without random jumps
    (`jumpy` False) the first jumps listed are the gaps' steps of 0 or 1 that hide whole wraps."""
    from pipeline.dbc import decode_frames
    from pipeline.frames.schema import ParseReport
    from pipeline.quality import can_quality, stale_s_from_vehicle
    from pipeline.quality.can import can_quality_streams
    from pipeline.vehicle.dbcs import vehicle_dbcs

    frames = _frames(seed, jumpy=jumpy)
    dbcs = vehicle_dbcs(VEHICLE)
    stale = stale_s_from_vehicle(VEHICLE)
    report = ParseReport(source="synthetic")
    decoded = decode_frames(frames, dbcs)
    want = can_quality(frames, report, dbcs, stale_s_by_message=stale, decoded=decoded)
    sas = next(r for r in want["ids"] if r["id"] == 0x2B0)
    assert sas["counter"]["jumps"] > (100 if jumpy else 20) and sas["gaps"] > 20
    assert sas["counter"]["repeats"] > 100 if jumpy else sas["counter"]["repeats"] == 0
    assert sas["counter"]["frames_lost"] > sas["counter"]["jumps"] * 3  # the wraps in the gaps count
    assert 0 < sas["checksum"]["failures"] < sas["checksum"]["checked"] and sas["short"] > 0

    rng = np.random.default_rng(seed + 100)
    cuts = np.unique(np.cumsum(rng.integers(7, 1_500, 40)))
    cuts = [0, *cuts[cuts < frames.height].tolist(), frames.height]
    streams = ChunkedStreams(dbcs, stale_s_by_message=stale)
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        streams.add(frames.slice(a, b - a))
    got = can_quality_streams(streams, report, dbcs, decoded=decoded, stale_s_by_message=stale)
    assert streams.recomputed == []
    assert json.dumps(got) == json.dumps(want)


@pytest.mark.parametrize("modulus", [16, 2**32])
def test_pair_histogram_counts_every_pair(modulus: int) -> None:
    """The (step, period) histogram the counter check keeps equals a plain count of the pairs, over chunks,
    for a 4-bit counter (one int64 key) and a 32-bit one (distinct rows)."""
    from collections import Counter

    from pipeline.quality.can_stream import _count_pairs, _pair_columns

    rng = np.random.default_rng(9)
    held: tuple[np.ndarray, np.ndarray, bool] = (np.zeros(0, np.int64), np.zeros(0, np.int64), False)
    want: Counter = Counter()
    for i in range(6):
        d = rng.integers(0, min(modulus, 40), 500)
        dt = rng.choice([10_000_000, 10_001_000, 9_999_000, 3_000_000_000 if i < 5 else 2**43], 500)
        held = _count_pairs(*held, d, dt, modulus)  # the last chunk's 2**43 ns periods: rows from there on
        want.update(zip(d.tolist(), dt.tolist(), strict=True))
    d, dt = _pair_columns(held[0], held[2], modulus)
    got = dict(zip(zip(d.tolist(), dt.tolist(), strict=True), held[1].tolist(), strict=True))
    assert held[2] and got == dict(want)
