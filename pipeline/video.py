"""Camera video I/O and the frame-shard store of the dataset's `frames` stage.

A drive's camera is `front.mp4` (MPEG-4 Part 2, fourcc mp4v, written by OpenCV) plus `front.frames.csv`
(`frame,t_ns`: one row per encoded frame, t_ns int64 UTC epoch nanoseconds).  Decoding counts what it
could not read (a truncated or corrupt tail, frames skipped mid-stream) in a `VideoReport` instead of
raising.  For training, decoded frames are resized (cv2.INTER_AREA) and stored as uint8 BGR arrays
[N, H, W, 3] in a few large .npy shards plus `index.parquet` (frame -> shard, offset, t_ns), read back
memory-mapped: never one file per frame.

MP4 files written here get their `moov` index moved in front of the media data ("faststart"), so a
file whose tail is lost (an interrupted copy, a full disk) still opens and yields every frame before
the cut.  A file whose writer died before writing `moov` at all cannot be opened by FFmpeg; that is
reported as zero frames decoded, all expected frames dropped.
"""

from __future__ import annotations

import json
import math
import os
import re
import struct
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import polars as pl
import pyarrow.parquet as pq

from pipeline.atomic import write_atomic

DEFAULT_FOURCC = "mp4v"
FALLBACK_CODECS = (("mp4v", ".mp4"), ("MJPG", ".avi"))
FRAME_INDEX_COLUMNS = ("frame", "t_ns")
SHARD_NAME = "frames-{:05d}.npy"
SHARD_RE = re.compile(r"^frames-(\d{5})\.npy$")
INDEX_NAME = "index.parquet"
SHARDS_FORMAT = "n2c.frame_shards/1"
_META_KEY = b"n2c.frame_shards"
# consecutive failed reads before the rest of the stream counts as lost: a damaged stretch mid-stream
# fails a few reads and decoding resumes; at the end of a stream every read fails (and fails fast)
_READ_RETRIES = 64
_MP4_SUFFIXES = (".mp4", ".mov", ".m4v")


class VideoCodecError(RuntimeError):
    """OpenCV here cannot write (or read back) the requested codec/container."""


# ---------------------------------------------------------------------------------------- writing


def codec_roundtrip_ok(fourcc: str, suffix: str) -> bool:
    """True if this OpenCV build can write a small video with `fourcc` into a `suffix` container
    and read every frame back."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "probe" + suffix)
        w = cv2.VideoWriter(path, cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), 10.0, (32, 16))
        if not w.isOpened():
            return False
        for k in range(3):
            w.write(np.full((16, 32, 3), 40 * k, dtype=np.uint8))
        w.release()
        cap = cv2.VideoCapture(path, cv2.CAP_FFMPEG)
        n = 0
        while cap.isOpened():
            ok, frame = cap.read()
            if not ok:
                break
            n += int(frame.shape == (16, 32, 3))
        cap.release()
        return n == 3


def choose_codec(candidates: Iterable[tuple[str, str]] = FALLBACK_CODECS) -> tuple[str, str]:
    """The first (fourcc, file suffix) that round-trips here: mp4v/.mp4, else MJPG/.avi."""
    tried = []
    for fourcc, suffix in candidates:
        if codec_roundtrip_ok(fourcc, suffix):
            return fourcc, suffix
        tried.append(f"{fourcc}{suffix}")
    raise VideoCodecError(f"no usable video codec in this OpenCV build (tried {', '.join(tried)})")


def _check_frame(frame: object, k: int, path: Path, shape: tuple[int, ...] | None) -> np.ndarray:
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        got = f"{frame.dtype} {frame.shape}" if isinstance(frame, np.ndarray) else type(frame).__name__
        raise ValueError(f"{path}: frame {k} must be a uint8 BGR array [H, W, 3], got {got}")
    if shape is not None and frame.shape != shape:
        raise ValueError(f"{path}: frame {k} has shape {frame.shape}, the video's frames are {shape}")
    return frame


def write_video(
    frames_iter: Iterable[np.ndarray],
    path: str | os.PathLike,
    fps: float,
    *,
    fourcc: str = DEFAULT_FOURCC,
    faststart: bool = True,
) -> int:
    """Encode BGR uint8 frames with OpenCV into `path` atomically; returns the number of frames.

    Width and height must be even (OpenCV's encoders silently crop odd sizes).  For .mp4/.mov the
    index is moved to the front (`faststart`) so that a truncated copy still decodes up to the cut.
    """
    path = Path(path)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"{path}: fps must be a positive number, got {fps}")
    if len(fourcc) != 4:
        raise ValueError(f"{path}: fourcc must be 4 characters, got {fourcc!r}")
    it = iter(frames_iter)
    try:
        first = _check_frame(next(it), 0, path, None)
    except StopIteration:
        raise ValueError(f"{path}: no frames to write") from None
    h, w = first.shape[:2]
    if w % 2 or h % 2:
        raise ValueError(f"{path}: frame size {w}x{h} must be even in both dimensions for video encoding")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    writer = cv2.VideoWriter(str(tmp), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), float(fps), (w, h))
    try:
        if not writer.isOpened():
            raise VideoCodecError(
                f"{path}: OpenCV cannot write fourcc {fourcc!r} into a {path.suffix or 'suffix-less'} file "
                f"here; choose_codec() finds one that works (MJPG/.avi is the usual fallback)"
            )
        writer.write(first)
        n = 1
        for frame in it:
            writer.write(_check_frame(frame, n, path, first.shape))
            n += 1
        writer.release()
        if faststart and path.suffix.lower() in _MP4_SUFFIXES:
            mp4_faststart(tmp)
        os.replace(tmp, path)
        return n
    finally:
        writer.release()
        tmp.unlink(missing_ok=True)


# --- MP4 "faststart": move moov in front of mdat ---------------------------------------------------

_CONTAINERS = {b"moov", b"trak", b"mdia", b"minf", b"stbl"}


def _boxes(f, start: int, end: int) -> Iterator[tuple[bytes, int, int, int]]:
    """ISO-BMFF boxes between file offsets [start, end): (type, offset, header size, total size)."""
    pos = start
    while pos + 8 <= end:
        f.seek(pos)
        size, kind = struct.unpack(">I4s", f.read(8))
        header = 8
        if size == 1:
            size = struct.unpack(">Q", f.read(8))[0]
            header = 16
        elif size == 0:
            size = end - pos
        if size < header or pos + size > end:
            raise ValueError(f"malformed MP4 box {kind!r} at offset {pos} (size {size})")
        yield kind, pos, header, size
        pos += size


def _shift_chunk_offsets(moov: bytearray, delta: int) -> None:
    """Add `delta` to every stco/co64 chunk offset inside a moov box (in place)."""

    def walk(start: int, end: int) -> None:
        pos = start
        while pos + 8 <= end:
            size, kind = struct.unpack_from(">I4s", moov, pos)
            header = 8
            if size == 1:
                size = struct.unpack_from(">Q", moov, pos + 8)[0]
                header = 16
            if size < header or pos + size > end:
                raise ValueError(f"malformed MP4 box {kind!r} inside moov")
            if kind in _CONTAINERS:
                walk(pos + header, pos + size)
            elif kind in (b"stco", b"co64"):
                count = struct.unpack_from(">I", moov, pos + header + 4)[0]
                fmt = f">{count}{'I' if kind == b'stco' else 'Q'}"
                at = pos + header + 8
                offsets = np.array(struct.unpack_from(fmt, moov, at), dtype=np.uint64) + np.uint64(delta)
                if kind == b"stco" and count and int(offsets.max()) > 0xFFFFFFFF:
                    raise OverflowError("chunk offsets exceed 32 bits after moving moov")
                struct.pack_into(fmt, moov, at, *offsets.tolist())
            pos += size

    walk(8, len(moov))


def mp4_faststart(path: str | os.PathLike) -> bool:
    """Rewrite an MP4 in place (atomically) with its moov box before mdat; False if already so or
    not applicable (no moov, 32-bit offsets would overflow)."""
    path = Path(path)
    total = path.stat().st_size
    with open(path, "rb") as f:
        boxes = list(_boxes(f, 0, total))
        kinds = [b[0] for b in boxes]
        if b"moov" not in kinds or b"mdat" not in kinds or kinds.index(b"moov") < kinds.index(b"mdat"):
            return False
        _, mpos, _, msize = boxes[kinds.index(b"moov")]
        f.seek(mpos)
        moov = bytearray(f.read(msize))
        try:
            _shift_chunk_offsets(moov, msize)
        except OverflowError:
            return False
        # moov goes right after ftyp (or first); all later boxes shift by its size
        at = 1 if kinds[0] == b"ftyp" else 0
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".faststart", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as out:
                for k, (kind, pos, _, size) in enumerate(boxes):
                    if k == at:
                        out.write(moov)
                    if kind == b"moov":
                        continue
                    f.seek(pos)
                    _copy_range(f, out, size)
                if at >= len(boxes):
                    out.write(moov)
            os.replace(tmp_name, path)
        finally:
            if os.path.exists(tmp_name):
                os.unlink(tmp_name)
    return True


def _copy_range(src, dst, n: int, bufsize: int = 1 << 20) -> None:
    while n > 0:
        chunk = src.read(min(bufsize, n))
        if not chunk:
            raise ValueError("unexpected end of file while copying")
        dst.write(chunk)
        n -= len(chunk)


# ---------------------------------------------------------------------------------------- reading


@dataclass
class VideoReport:
    """What decoding a video achieved: frames decoded against frames expected, and which were lost.

    `frames_expected` is the caller's count (the frames CSV) or else the container's own frame count;
    `dropped` lists expected frame indices that never decoded (a truncated tail shows as one range).
    """

    path: str
    opened: bool = False
    frames_decoded: int = 0
    frames_expected: int | None = None
    container_frames: int | None = None
    fps: float | None = None
    width: int | None = None
    height: int | None = None
    dropped: list[int] = field(default_factory=list)
    out_of_order: int = 0
    beyond_expected: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.opened and not self.dropped and not self.out_of_order and not self.beyond_expected

    def dropped_ranges(self) -> list[tuple[int, int]]:
        """Dropped indices as inclusive (first, last) ranges."""
        if not self.dropped:
            return []
        d = np.asarray(self.dropped)
        brk = np.flatnonzero(np.diff(d) != 1)
        starts = np.concatenate([[0], brk + 1])
        ends = np.concatenate([brk, [len(d) - 1]])
        return [(int(d[a]), int(d[b])) for a, b in zip(starts, ends, strict=True)]

    def summary(self) -> str:
        exp = "?" if self.frames_expected is None else str(self.frames_expected)
        s = f"{self.path}: {self.frames_decoded}/{exp} frames decoded"
        if self.dropped:
            rng = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in self.dropped_ranges()[:5])
            s += f"; {len(self.dropped)} dropped ({rng}{', ...' if len(self.dropped_ranges()) > 5 else ''})"
        if self.notes:
            s += "; " + "; ".join(self.notes)
        return s

    def to_dict(self) -> dict[str, object]:
        return {
            "path": self.path,
            "opened": self.opened,
            "frames_decoded": self.frames_decoded,
            "frames_expected": self.frames_expected,
            "container_frames": self.container_frames,
            "fps": self.fps,
            "width": self.width,
            "height": self.height,
            "dropped": len(self.dropped),
            "dropped_ranges": self.dropped_ranges(),
            "out_of_order": self.out_of_order,
            "beyond_expected": self.beyond_expected,
            "notes": self.notes,
        }


class VideoStream:
    """Iterable of (frame index, BGR frame) over a video; `report` is complete once iteration ends.

    The index of each frame comes from its presentation time (FFmpeg's frame position), so frames lost
    mid-stream show as gaps, not as a silent renumbering.  Iterating again re-opens the file.
    """

    def __init__(self, path: str | os.PathLike, expect_frames: int | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"video not found: {self.path}")
        if expect_frames is not None and expect_frames < 0:
            raise ValueError(f"{self.path}: expect_frames must be >= 0, got {expect_frames}")
        self.expect_frames = expect_frames
        self.report = VideoReport(str(self.path), frames_expected=expect_frames)

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        rep = self.report = VideoReport(str(self.path), frames_expected=self.expect_frames)
        cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        seen: list[int] = []
        try:
            if not cap.isOpened():
                rep.notes.append(
                    "container could not be opened (corrupt, or an MP4 cut before its index was written)"
                )
                return
            rep.opened = True
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            rep.container_frames = count if count > 0 else None
            fps = cap.get(cv2.CAP_PROP_FPS)
            rep.fps = float(fps) if fps and math.isfinite(fps) and fps > 0 else None
            if rep.frames_expected is None:
                rep.frames_expected = rep.container_frames
            elif rep.container_frames is not None and rep.container_frames != rep.frames_expected:
                rep.notes.append(
                    f"container says {rep.container_frames} frames, {rep.frames_expected} expected"
                )
            if self.path.suffix.lower() == ".avi":
                rep.notes.append(
                    "AVI carries no per-frame timestamps: a frame lost mid-stream shifts later indices"
                )
            last = -1
            failures = 0
            while True:
                ok, frame = cap.read()
                if not ok:
                    failures += 1
                    if failures > _READ_RETRIES:
                        break
                    continue
                failures = 0
                idx = self._index_of_current(cap, rep.fps, last)
                if idx <= last:
                    rep.out_of_order += 1
                    idx = last + 1
                last = idx
                if rep.width is None:
                    rep.height, rep.width = frame.shape[:2]
                seen.append(idx)
                rep.frames_decoded += 1
                yield idx, frame
        except GeneratorExit:
            rep.notes.append(f"reading stopped by the caller after {rep.frames_decoded} frames")
            raise
        finally:
            cap.release()
            self._finish(seen)

    @staticmethod
    def _index_of_current(cap: cv2.VideoCapture, fps: float | None, last: int) -> int:
        """Frame index of the frame just read, from its presentation time (FFmpeg's frame counter,
        CAP_PROP_POS_FRAMES, only counts decoded frames and would renumber across a gap)."""
        if fps:
            ms = cap.get(cv2.CAP_PROP_POS_MSEC)
            if math.isfinite(ms) and ms >= 0:
                return int(round(ms * fps / 1000.0))
        return last + 1

    def _finish(self, seen: list[int]) -> None:
        rep = self.report
        exp = rep.frames_expected
        got = np.asarray(seen, dtype=np.int64)
        if exp is None:
            # nothing to compare against: gaps between decoded frames are still losses
            exp = int(got.max()) + 1 if len(got) else 0
        mask = np.zeros(max(exp, int(got.max()) + 1 if len(got) else 0), dtype=bool)
        mask[got] = True
        rep.dropped = np.flatnonzero(~mask[:exp]).tolist()
        rep.beyond_expected = int(mask[exp:].sum())
        if rep.beyond_expected:
            rep.notes.append(f"{rep.beyond_expected} frames decoded beyond the {exp} expected")
        if rep.dropped and rep.dropped[-1] == exp - 1 and len(got) and rep.dropped[0] > int(got.max()):
            rep.notes.append(
                f"stream ends early: last decoded frame {int(got.max())}, expected up to {exp - 1}"
            )


def read_video(path: str | os.PathLike, *, expect_frames: int | None = None) -> VideoStream:
    """Decode a video lazily as (index, BGR frame) pairs; losses are counted in `.report`, not raised."""
    return VideoStream(path, expect_frames)


# ------------------------------------------------------------------------------------ frame index CSV


def write_frame_index(
    path_csv: str | os.PathLike, frame_index: Iterable[int] | np.ndarray, t_ns: Iterable[int] | np.ndarray
) -> int:
    """Write `front.frames.csv` (columns frame,t_ns; one row per encoded frame) atomically; returns rows."""
    path = Path(path_csv)
    frames = np.asarray(list(frame_index) if not isinstance(frame_index, np.ndarray) else frame_index)
    times = np.asarray(list(t_ns) if not isinstance(t_ns, np.ndarray) else t_ns)
    if frames.ndim != 1 or times.ndim != 1 or len(frames) != len(times):
        raise ValueError(
            f"{path}: frame_index and t_ns must be 1-D of equal length ({frames.shape} vs {times.shape})"
        )
    for name, arr in (("frame", frames), ("t_ns", times)):
        if len(arr) and not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(f"{path}: {name} must be integers (t_ns as int64 UTC epoch ns), got {arr.dtype}")
    frames, times = frames.astype(np.int64), times.astype(np.int64)
    _check_increasing(frames, "frame", path)
    _check_increasing(times, "t_ns", path)
    if len(frames) and frames[0] < 0:
        raise ValueError(f"{path}: frame indices must be >= 0 (row 1 has {frames[0]})")
    write_atomic(path, lambda tmp: pl.DataFrame({"frame": frames, "t_ns": times}).write_csv(tmp))
    return len(frames)


def read_frame_index(path_csv: str | os.PathLike) -> pl.DataFrame:
    """Read and validate a frames CSV into (frame Int64, t_ns Int64); errors name the file and line."""
    path = Path(path_csv)
    with open(path, encoding="utf-8") as f:
        header = f.readline().strip()
    if tuple(c.strip() for c in header.split(",")) != FRAME_INDEX_COLUMNS:
        raise ValueError(f"{path}:1: header must be 'frame,t_ns', got {header!r}")
    raw = pl.read_csv(path, infer_schema=False)
    df = raw.select(pl.col(c).str.strip_chars().cast(pl.Int64, strict=False) for c in FRAME_INDEX_COLUMNS)
    bad = df.with_row_index("row").filter(pl.col("frame").is_null() | pl.col("t_ns").is_null())
    if len(bad):
        r = int(bad["row"][0])
        line = ",".join("" if v is None else str(v) for v in raw.row(r))
        raise ValueError(f"{path}:{r + 2}: expected two integers 'frame,t_ns', got {line!r}")
    _check_increasing(df["frame"].to_numpy(), "frame", path)
    _check_increasing(df["t_ns"].to_numpy(), "t_ns", path)
    return df


def _check_increasing(a: np.ndarray, name: str, path: Path) -> None:
    bad = np.flatnonzero(np.diff(a) <= 0)
    if len(bad):
        i = int(bad[0]) + 1
        raise ValueError(
            f"{path}: {name} must strictly increase; data row {i + 1} has {a[i]} after {a[i - 1]}"
        )


# -------------------------------------------------------------------------------------- frame shards


@dataclass(frozen=True)
class ShardIndex:
    """What `write_frame_shards` stored: frame size, shard files and the frame -> (shard, offset) table."""

    root: Path
    width: int
    height: int
    shard_files: tuple[str, ...]
    shard_sizes: tuple[int, ...]
    table: pl.DataFrame  # frame Int64, shard Int32, offset Int32, t_ns Int64 (null where unknown)
    meta: dict[str, object]

    @property
    def n_frames(self) -> int:
        return len(self.table)


def _npy_header(shape: tuple[int, ...], length: int | None = None) -> bytes:
    """An .npy v1.0 header for uint8 C-order data, padded to `length` bytes (or a multiple of 64)."""
    d = "{'descr': '|u1', 'fortran_order': False, 'shape': " + repr(tuple(shape)) + ", }"
    base = 10 + len(d) + 1
    total = length if length is not None else -(-base // 64) * 64
    if total < base or total - 10 > 0xFFFF:
        raise ValueError("npy header does not fit")
    return (
        b"\x93NUMPY\x01\x00"
        + struct.pack("<H", total - 10)
        + (d + " " * (total - base) + "\n").encode("latin1")
    )


class _ShardWriter:
    """Writes one shard through a memory map preallocated for `cap` frames; a short last shard gets
    its header rewritten (same length) and the file truncated, so no frame is copied twice."""

    def __init__(self, path: Path, cap: int, hw: tuple[int, int]) -> None:
        self.path = path
        self.tmp = path.with_name(f".{path.name}.tmp")
        self.cap, self.hw = cap, hw
        self.mm = np.lib.format.open_memmap(self.tmp, mode="w+", dtype=np.uint8, shape=(cap, *hw, 3))
        self.header_len = int(self.mm.offset)
        self.n = 0

    def add(self, frame: np.ndarray) -> None:
        self.mm[self.n] = frame
        self.n += 1

    def close(self) -> int:
        self.mm.flush()
        del self.mm
        if self.n < self.cap:
            header = _npy_header((self.n, *self.hw, 3), self.header_len)
            with open(self.tmp, "r+b") as f:
                f.write(header)
                f.truncate(self.header_len + self.n * self.hw[0] * self.hw[1] * 3)
        os.replace(self.tmp, self.path)
        return self.n

    def abort(self) -> None:
        self.mm = None
        self.tmp.unlink(missing_ok=True)


def write_frame_shards(
    frames_iter: Iterable[np.ndarray | tuple[int, np.ndarray]],
    out_dir: str | os.PathLike,
    *,
    size: tuple[int, int] | None = None,
    shard_frames: int = 2048,
    frame_times: pl.DataFrame | None = None,
    extra_meta: dict[str, object] | Callable[[], dict[str, object]] | None = None,
) -> ShardIndex:
    """Store frames (bare arrays, or (frame index, array) pairs as `read_video` yields) resized to
    `size` = (W, H) with cv2.INTER_AREA in .npy shards of `shard_frames` plus `index.parquet`.

    `frame_times` (frame, t_ns), e.g. from `read_frame_index`, fills the index's t_ns (null where a
    frame has no row).  `extra_meta` (or a callable giving it, called once every frame is written)
    is merged into the index metadata.  Shards of an earlier run that the new index lacks are removed.
    """
    root = Path(out_dir)
    if shard_frames < 1:
        raise ValueError(f"shard_frames must be >= 1, got {shard_frames}")
    if size is not None and (len(size) != 2 or min(size) < 1):
        raise ValueError(f"size must be (width, height) in pixels, got {size}")
    root.mkdir(parents=True, exist_ok=True)
    frames: list[int] = []
    shard_ids: list[int] = []
    offsets: list[int] = []
    files: list[str] = []
    sizes: list[int] = []
    hw: tuple[int, int] | None = (size[1], size[0]) if size is not None else None
    writer: _ShardWriter | None = None
    last = -1
    try:
        for k, item in enumerate(frames_iter):
            idx, frame = item if isinstance(item, tuple) else (k, item)
            idx = int(idx)
            if idx <= last:
                raise ValueError(
                    f"{root}: frame indices must strictly increase; item {k} has {idx} after {last}"
                )
            last = idx
            _check_frame(frame, idx, root, None)
            if hw is None:
                hw = (frame.shape[0], frame.shape[1])
            if frame.shape[:2] != hw:
                frame = cv2.resize(frame, (hw[1], hw[0]), interpolation=cv2.INTER_AREA)
            if writer is None:
                files.append(SHARD_NAME.format(len(files)))
                writer = _ShardWriter(root / files[-1], shard_frames, hw)
            frames.append(idx)
            shard_ids.append(len(files) - 1)
            offsets.append(writer.n)
            writer.add(frame)
            if writer.n == shard_frames:
                sizes.append(writer.close())
                writer = None
        if writer is not None:
            sizes.append(writer.close())
            writer = None
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    hw = hw or (0, 0)
    table = pl.DataFrame(
        {
            "frame": np.asarray(frames, dtype=np.int64),
            "shard": np.asarray(shard_ids, dtype=np.int32),
            "offset": np.asarray(offsets, dtype=np.int32),
        }
    )
    if frame_times is not None:
        times = frame_times.select(pl.col("frame").cast(pl.Int64), pl.col("t_ns").cast(pl.Int64))
        table = table.join(times, on="frame", how="left", maintain_order="left")
    else:
        table = table.with_columns(pl.lit(None, dtype=pl.Int64).alias("t_ns"))
    meta: dict[str, object] = {
        "format": SHARDS_FORMAT,
        "width": hw[1],
        "height": hw[0],
        "channels": 3,
        "colour": "BGR",
        "dtype": "uint8",
        "shard_frames": shard_frames,
        "resize": "cv2.INTER_AREA",
        "shards": [{"file": f, "frames": n} for f, n in zip(files, sizes, strict=True)],
        "frames_without_time": int(table["t_ns"].null_count()),
        **((extra_meta() if callable(extra_meta) else extra_meta) or {}),
    }
    arrow = table.to_arrow()
    arrow = arrow.replace_schema_metadata(
        {**(arrow.schema.metadata or {}), _META_KEY: json.dumps(meta).encode()}
    )
    write_atomic(root / INDEX_NAME, lambda tmp: pq.write_table(arrow, tmp))
    keep = set(files)
    for p in root.iterdir():
        if SHARD_RE.match(p.name) and p.name not in keep:
            p.unlink()
    return ShardIndex(root, hw[1], hw[0], tuple(files), tuple(sizes), table, meta)


class FrameShards:
    """Memory-mapped random access to a frame-shard directory: `get(frames)` reads only those frames."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        index = self.root / INDEX_NAME
        if not index.is_file():
            raise FileNotFoundError(f"no {INDEX_NAME} in {self.root}")
        arrow = pq.read_table(index)
        raw = (arrow.schema.metadata or {}).get(_META_KEY)
        if raw is None:
            raise ValueError(f"{index}: not a frame-shard index (no {_META_KEY.decode()} metadata)")
        self.meta = json.loads(raw)
        if self.meta.get("format") != SHARDS_FORMAT:
            raise ValueError(
                f"{index}: unsupported format {self.meta.get('format')!r}, expected {SHARDS_FORMAT}"
            )
        self.width, self.height = int(self.meta["width"]), int(self.meta["height"])
        self.table = pl.from_arrow(arrow)
        self._shards: list[np.ndarray] = []
        for k, s in enumerate(self.meta["shards"]):
            path = self.root / s["file"]
            if not path.is_file():
                raise FileNotFoundError(f"{index}: shard {k} ({s['file']}) is missing")
            mm = np.load(path, mmap_mode="r")
            want = (int(s["frames"]), self.height, self.width, 3)
            if mm.shape != want or mm.dtype != np.uint8:
                raise ValueError(f"{path}: holds {mm.dtype} {mm.shape}, the index says uint8 {want}")
            self._shards.append(mm)
        self._frames = self.table["frame"].to_numpy()
        self._shard = self.table["shard"].to_numpy()
        self._offset = self.table["offset"].to_numpy()
        n_in = np.bincount(self._shard, minlength=len(self._shards)) if len(self._shard) else np.zeros(0, int)
        for k, mm in enumerate(self._shards):
            if (
                k >= len(n_in)
                or n_in[k] != len(mm)
                or (len(mm) and self._offset[self._shard == k].max() >= len(mm))
            ):
                raise ValueError(f"{index}: rows for shard {k} do not match its {len(mm)} frames")
        if len(self._frames) and (np.diff(self._frames) <= 0).any():
            raise ValueError(f"{index}: frame column is not strictly increasing")

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def frames(self) -> np.ndarray:
        """Frame indices held, ascending."""
        return self._frames

    def get(self, frame_indices: Iterable[int] | np.ndarray | int) -> np.ndarray:
        """Frames [k, H, W, 3] uint8 for the given frame indices, in the order asked (KeyError if absent)."""
        want = np.atleast_1d(np.asarray(frame_indices, dtype=np.int64))
        pos = np.searchsorted(self._frames, want)
        pos_c = np.minimum(pos, max(len(self._frames) - 1, 0))
        missing = (
            (pos >= len(self._frames)) | (self._frames[pos_c] != want)
            if len(self._frames)
            else np.ones(len(want), bool)
        )
        if missing.any():
            raise KeyError(
                f"{self.root}: frames not stored: {want[missing][:5].tolist()}"
                f"{' ...' if missing.sum() > 5 else ''} ({int(missing.sum())} missing)"
            )
        out = np.empty((len(want), self.height, self.width, 3), dtype=np.uint8)
        shard, offset = self._shard[pos], self._offset[pos]
        for k in np.unique(shard).tolist():
            sel = np.flatnonzero(shard == k)
            out[sel] = self._shards[k][offset[sel]]
        return out

    def t_ns(self, frame_indices: Iterable[int] | np.ndarray) -> np.ndarray:
        """Timestamps (int64 ns; -1 where unknown) of the given frames."""
        want = np.atleast_1d(np.asarray(frame_indices, dtype=np.int64))
        pos = np.searchsorted(self._frames, want)
        if (pos >= len(self._frames)).any() or (
            self._frames[np.minimum(pos, len(self._frames) - 1)] != want
        ).any():
            raise KeyError(f"{self.root}: some of the frames are not stored")
        return self.table["t_ns"].fill_null(-1).to_numpy()[pos]


def open_frame_shards(root: str | os.PathLike) -> FrameShards:
    """Open a frame-shard directory written by `write_frame_shards` for memory-mapped reads."""
    return FrameShards(root)


def extract_frames(
    video_path: str | os.PathLike,
    frames_csv: str | os.PathLike | None,
    out_dir: str | os.PathLike,
    *,
    size: tuple[int, int] | None = None,
    shard_frames: int = 2048,
) -> tuple[ShardIndex, VideoReport]:
    """The `frames` stage for one drive: decode the video (expecting one frame per CSV row), resize and
    shard the frames with their timestamps; the decode report goes into the index metadata too."""
    times = read_frame_index(frames_csv) if frames_csv is not None else None
    stream = read_video(video_path, expect_frames=len(times) if times is not None else None)
    index = write_frame_shards(
        stream,
        out_dir,
        size=size,
        shard_frames=shard_frames,
        frame_times=times,
        extra_meta=lambda: {"video": stream.report.to_dict(), "source_video": os.fspath(video_path)},
    )
    return index, stream.report


__all__ = [
    "DEFAULT_FOURCC",
    "FrameShards",
    "ShardIndex",
    "VideoCodecError",
    "VideoReport",
    "VideoStream",
    "choose_codec",
    "codec_roundtrip_ok",
    "extract_frames",
    "mp4_faststart",
    "open_frame_shards",
    "read_frame_index",
    "read_video",
    "write_frame_index",
    "write_frame_shards",
    "write_video",
]
