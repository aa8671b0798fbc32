"""Video I/O and frame shards: rendered frames through OpenCV's encoder and back, damaged files, shards.

Oracles: the frames we wrote (PSNR against the originals), the byte layout of MP4 boxes parsed here
with struct, numpy's own .npy reader, cv2.resize itself for the resize.
"""

from __future__ import annotations

import json
import struct

import cv2
import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest

from pipeline.sim.camera import CameraParams, Lighting, render_frames
from pipeline.video import codec as video
from pipeline.video.codec import (
    VideoCodecError,
    choose_codec,
    codec_roundtrip_ok,
    extract_frames,
    read_video,
    write_video,
)
from pipeline.video.frame_store import (
    open_frame_shards,
    read_frame_index,
    write_frame_index,
    write_frame_shards,
)

N = 90
FPS = 30.0
T0_NS = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    x = np.arange(-20.0, 400.0, 0.5)
    h = 0.002 * x  # a gentle left bend
    xs = np.concatenate([[0.0], np.cumsum(np.cos(h[:-1])) * 0.5]) - 20.0
    ys = np.concatenate([[0.0], np.cumsum(np.sin(h[:-1])) * 0.5])
    k = np.arange(N)
    px = 10.0 + 0.5 * k
    return list(
        render_frames(
            xs,
            ys,
            h,
            3.5,
            px,
            np.interp(px, xs, ys) + 0.2 * np.sin(k / 9),
            np.interp(px, xs, h),
            Lighting("shadows", seed=4),
            CameraParams(),
        )
    )


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float(10 * np.log10(255.0**2 / max(mse, 1e-12)))


def top_level_boxes(path) -> list[bytes]:
    data = open(path, "rb").read()
    pos, kinds = 0, []
    while pos + 8 <= len(data):
        size, kind = struct.unpack(">I4s", data[pos : pos + 8])
        if size == 1:
            size = struct.unpack(">Q", data[pos + 8 : pos + 16])[0]
        kinds.append(kind)
        pos += size if size else len(data)
    return kinds


def truncate(src, dst, keep: float) -> None:
    data = open(src, "rb").read()
    open(dst, "wb").write(data[: int(len(data) * keep)])


def test_opencv_here_writes_and_reads_mp4v():
    assert codec_roundtrip_ok("mp4v", ".mp4")
    assert codec_roundtrip_ok("MJPG", ".avi")
    assert choose_codec() == ("mp4v", ".mp4")
    assert not codec_roundtrip_ok("ZZZZ", ".mp4")


def test_mp4v_roundtrip_count_psnr_and_frames_csv(frames, tmp_path):
    video, csv = tmp_path / "front.mp4", tmp_path / "front.frames.csv"
    assert write_video(iter(frames), video, FPS) == N
    t_ns = T0_NS + np.arange(N, dtype=np.int64) * 33_333_333
    assert write_frame_index(csv, np.arange(N), t_ns) == N
    stream = read_video(video, expect_frames=N)
    got = list(stream)
    assert [i for i, _ in got] == list(range(N))
    worst = min(psnr(f, frames[i]) for i, f in got)
    assert worst > 30.0, worst  # mp4v is lossy, but not that lossy
    rep = stream.report
    assert rep.ok and rep.frames_decoded == N and rep.dropped == []
    assert (rep.width, rep.height, rep.fps) == (200, 66, FPS)
    idx = read_frame_index(csv)
    assert idx.columns == ["frame", "t_ns"] and idx.schema["t_ns"] == pl.Int64
    assert len(idx) == rep.frames_decoded
    assert idx["t_ns"].to_list() == t_ns.tolist()
    assert open(csv).readline().strip() == "frame,t_ns"
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp files left


def test_faststart_moves_index_and_decodes_identically(frames, tmp_path):
    fast, slow = tmp_path / "fast.mp4", tmp_path / "slow.mp4"
    write_video(frames[:30], fast, FPS)
    write_video(frames[:30], slow, FPS, faststart=False)
    kf, ks = top_level_boxes(fast), top_level_boxes(slow)
    assert kf.index(b"moov") < kf.index(b"mdat")
    assert ks.index(b"moov") > ks.index(b"mdat")
    a = [f for _, f in read_video(fast)]
    b = [f for _, f in read_video(slow)]
    assert len(a) == len(b) == 30
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize(("fourcc", "suffix"), [("mp4v", ".mp4"), ("MJPG", ".avi")])
def test_truncated_video_reports_missing_tail(frames, tmp_path, fourcc, suffix):
    full, cut = tmp_path / f"full{suffix}", tmp_path / f"cut{suffix}"
    write_video(frames, full, FPS, fourcc=fourcc)
    truncate(full, cut, 0.7)
    stream = read_video(cut, expect_frames=N)
    got = list(stream)  # must not raise
    rep = stream.report
    n = rep.frames_decoded
    assert len(got) == n
    assert 0.4 * N < n < 0.9 * N, n
    assert rep.dropped == list(range(n, N))
    assert rep.dropped_ranges() == [(n, N - 1)]
    assert not rep.ok
    assert "stream ends early" in rep.summary()
    assert [i for i, _ in got] == list(range(n))
    assert min(psnr(f, frames[i]) for i, f in got[:-1]) > 30.0  # the surviving frames are the right ones


def test_mp4_cut_before_its_index_is_a_report_not_a_crash(frames, tmp_path):
    full, cut = tmp_path / "full.mp4", tmp_path / "cut.mp4"
    write_video(frames[:40], full, FPS, faststart=False)  # moov at the end, as a crashed writer leaves it
    truncate(full, cut, 0.7)
    stream = read_video(cut, expect_frames=40)
    assert list(stream) == []
    rep = stream.report
    assert not rep.opened and rep.frames_decoded == 0 and rep.dropped == list(range(40))
    assert "could not be opened" in rep.summary()


def test_write_video_rejects_bad_input_and_leaves_nothing(tmp_path, frames):
    path = tmp_path / "v.mp4"
    with pytest.raises(ValueError, match="must be even"):
        write_video([np.zeros((67, 200, 3), np.uint8)], path, FPS)
    with pytest.raises(ValueError, match="no frames"):
        write_video([], path, FPS)
    bad = frames[:5] + [np.zeros((66, 202, 3), np.uint8)]
    with pytest.raises(ValueError, match="frame 5 has shape"):
        write_video(bad, path, FPS)
    with pytest.raises(ValueError, match="frame 0 must be a uint8 BGR"):
        write_video([np.zeros((66, 200), np.uint8)], path, FPS)
    with pytest.raises(VideoCodecError, match="MJPG"):
        write_video(frames[:2], path, FPS, fourcc="ZZZZ")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(FileNotFoundError):
        read_video(tmp_path / "absent.mp4")


def test_frame_index_csv_validation(tmp_path):
    p = tmp_path / "front.frames.csv"
    with pytest.raises(ValueError, match="t_ns must strictly increase; data row 3"):
        write_frame_index(p, [0, 1, 2], [10, 20, 20])
    with pytest.raises(ValueError, match="must be integers"):
        write_frame_index(p, [0, 1], [1.5, 2.5])
    p.write_text("frame,t_ns\n0,100\n1,oops\n2,300\n")
    with pytest.raises(ValueError, match=r"front.frames.csv:3: expected two integers"):
        read_frame_index(p)
    p.write_text("idx,time\n0,100\n")
    with pytest.raises(ValueError, match="header must be 'frame,t_ns'"):
        read_frame_index(p)
    p.write_text("frame,t_ns\n0,100\n2,90\n")
    with pytest.raises(ValueError, match="t_ns must strictly increase"):
        read_frame_index(p)


def random_frames(n: int, hw=(66, 200), seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (*hw, 3), dtype=np.uint8) for _ in range(n)]


def test_shards_roundtrip_exactly_with_few_files(tmp_path):
    src = random_frames(50)
    times = pl.DataFrame({"frame": np.arange(50), "t_ns": T0_NS + np.arange(50) * 40_000_000})
    idx = write_frame_shards(iter(src), tmp_path / "shards", shard_frames=16, frame_times=times)
    files = sorted(p.name for p in (tmp_path / "shards").iterdir())
    assert files == [
        "frames-00000.npy",
        "frames-00001.npy",
        "frames-00002.npy",
        "frames-00003.npy",
        "index.parquet",
    ]
    assert idx.shard_sizes == (16, 16, 16, 2) and idx.n_frames == 50 and (idx.width, idx.height) == (200, 66)
    # numpy's own reader agrees with the index (incl. the rewritten header of the short last shard)
    last = np.load(tmp_path / "shards" / "frames-00003.npy")
    assert last.shape == (2, 66, 200, 3) and np.array_equal(last, np.stack(src[48:]))
    table = pl.read_parquet(tmp_path / "shards" / "index.parquet")
    assert table.columns == ["frame", "shard", "offset", "t_ns"]
    assert table.row(20) == (20, 1, 4, T0_NS + 20 * 40_000_000)
    meta = json.loads(pq.read_schema(tmp_path / "shards" / "index.parquet").metadata[b"n2c.frame_shards"])
    assert meta["colour"] == "BGR" and meta["frames_without_time"] == 0
    fs = open_frame_shards(tmp_path / "shards")
    assert len(fs) == 50
    assert np.array_equal(fs.get(np.arange(50)), np.stack(src))
    assert fs.t_ns([0, 49]).tolist() == [T0_NS, T0_NS + 49 * 40_000_000]


def test_memory_mapped_random_access_returns_the_right_frames(tmp_path):
    src = random_frames(40, seed=3)
    # sparse frame indices, as after dropped frames: pairs (index, frame)
    ids = np.arange(40) * 3 + 5
    write_frame_shards(zip(ids.tolist(), src, strict=True), tmp_path, shard_frames=7)
    fs = open_frame_shards(tmp_path)
    assert all(isinstance(m, np.memmap) for m in fs._shards)
    want = [ids[33], ids[2], ids[2], ids[20], ids[6]]  # any order, repeats, across shards
    got = fs.get(want)
    assert got.shape == (5, 66, 200, 3) and not isinstance(got, np.memmap)
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g, src[int(np.flatnonzero(ids == w)[0])])
    assert np.array_equal(fs.get(int(ids[7]))[0], src[7])
    with pytest.raises(KeyError, match=r"frames not stored: \[6\]"):
        fs.get([5, 6])
    assert fs.t_ns([5]).tolist() == [-1]  # no frame_times given: unknown


def test_shards_resize_with_inter_area_and_replace_stale_shards(tmp_path):
    src = random_frames(12, hw=(480, 640), seed=5)
    idx = write_frame_shards(src, tmp_path, size=(200, 66), shard_frames=4)
    assert idx.shard_sizes == (4, 4, 4)
    fs = open_frame_shards(tmp_path)
    expect = cv2.resize(src[9], (200, 66), interpolation=cv2.INTER_AREA)
    assert np.array_equal(fs.get([9])[0], expect)
    write_frame_shards(src[:3], tmp_path, size=(200, 66), shard_frames=4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames-00000.npy", "index.parquet"]
    assert len(open_frame_shards(tmp_path)) == 3
    with pytest.raises(ValueError, match="strictly increase"):
        write_frame_shards([(0, src[0]), (0, src[1])], tmp_path / "x")


def test_open_frame_shards_detects_a_damaged_store(tmp_path):
    write_frame_shards(random_frames(10), tmp_path, shard_frames=4)
    (tmp_path / "frames-00001.npy").unlink()
    with pytest.raises(FileNotFoundError, match="shard 1"):
        open_frame_shards(tmp_path)
    write_frame_shards(random_frames(10), tmp_path, shard_frames=4)
    np.save(tmp_path / "frames-00002.npy", np.zeros((1, 66, 200, 3), np.uint8))
    with pytest.raises(ValueError, match="the index says"):
        open_frame_shards(tmp_path)


def test_extract_frames_stage_from_damaged_video(frames, tmp_path):
    video, csv = tmp_path / "front.mp4", tmp_path / "front.frames.csv"
    write_video(frames, video, FPS)
    write_frame_index(csv, np.arange(N), T0_NS + np.arange(N) * 33_333_333)
    truncate(video, tmp_path / "cut.mp4", 0.7)
    idx, rep = extract_frames(tmp_path / "cut.mp4", csv, tmp_path / "shards", size=(100, 34), shard_frames=32)
    assert rep.frames_decoded == idx.n_frames < N
    assert idx.table["t_ns"].to_list() == (T0_NS + np.arange(idx.n_frames) * 33_333_333).tolist()
    meta = json.loads(pq.read_schema(tmp_path / "shards" / "index.parquet").metadata[b"n2c.frame_shards"])
    assert meta["video"]["dropped"] == N - idx.n_frames
    assert meta["video"]["frames_expected"] == N
    fs = open_frame_shards(tmp_path / "shards")
    small = cv2.resize(frames[10], (100, 34), interpolation=cv2.INTER_AREA)
    assert psnr(fs.get([10])[0], small) > 30.0


def test_damage_mid_stream_shows_as_a_gap_at_the_right_place(frames, tmp_path):
    full, bad = tmp_path / "full.mp4", tmp_path / "bad.mp4"
    write_video(frames, full, FPS)
    data = bytearray(full.read_bytes())
    at = int(len(data) * 0.4)
    data[at : at + 1500] = np.random.default_rng(0).integers(0, 256, 1500, dtype=np.uint8).tobytes()
    bad.write_bytes(bytes(data))
    stream = read_video(bad, expect_frames=N)
    got = dict(stream)
    rep = stream.report
    assert rep.frames_decoded + len(rep.dropped) == N
    assert rep.dropped and 0 < rep.dropped[0] and rep.dropped[-1] < N - 1  # a hole, not a lost tail
    # frames are numbered by their timestamps: well after the hole each index still holds its own frame
    after = [i for i in got if i > rep.dropped[-1] + 15]
    assert len(after) > 10
    assert min(psnr(got[i], frames[i]) for i in after) > 30.0


def test_video_re_exports_the_frame_store_and_leaves_no_temp_files(frames, tmp_path):
    """The frame store moved to video.frame_store; pipeline.video.codec still offers it. Writes through
    pipeline.core.atomic leave only the final files, readable by everyone (mode 644)."""
    import pipeline.video.frame_store as store

    for name in store.__all__:
        assert getattr(video, name) is getattr(store, name)
    path = tmp_path / "v" / "front.mp4"
    write_video(frames[:10], path, FPS)
    write_frame_index(tmp_path / "v" / "front.frames.csv", range(10), T0_NS + np.arange(10) * 33_000_000)
    write_frame_shards(read_video(path), tmp_path / "shards", size=(64, 32), shard_frames=4)
    files = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if p.is_file())
    assert files == ["shards/frames-00000.npy", "shards/frames-00001.npy", "shards/frames-00002.npy",
                     "shards/index.parquet", "v/front.frames.csv", "v/front.mp4"]
    assert {(tmp_path / f).stat().st_mode & 0o777 for f in files} == {0o644}
