"""Camera video I/O: encode frames into a video, decode a video counting what was lost, and the `frames`
stage's `extract_frames` (video -> frame shards).

A drive's camera is `front.mp4` (MPEG-4 Part 2, fourcc mp4v, written by OpenCV) plus `front.frames.csv`
(`frame,t_ns`: one row per encoded frame, t_ns int64 UTC epoch nanoseconds).  Decoding counts what it
could not read (a truncated or corrupt tail, frames skipped mid-stream) in a `VideoReport` instead of
raising.  The frames CSV and the frame-shard store the decoded frames go into are `pipeline.video.frame_store`
(re-exported here).

MP4 files written here get their `moov` index moved in front of the media data ("faststart"), so a
file whose tail is lost (an interrupted copy, a full disk) still opens and yields every frame before
the cut.  A file whose writer died before writing `moov` at all cannot be opened by FFmpeg; that is
reported as zero frames decoded, all expected frames dropped.
"""

from __future__ import annotations

import math
import os
import struct
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.core.atomic import move_into_place, temp_path, write_atomic
from pipeline.core.startup import lazy_import
from pipeline.video.frame_store import (
    FrameShards,
    ShardIndex,
    check_frame,
    open_frame_shards,
    read_frame_index,
    write_frame_index,
    write_frame_shards,
)

cv2 = lazy_import("cv2")  # on first use: a stage process imports this module before its work

DEFAULT_FOURCC = "mp4v"
FALLBACK_CODECS = (("mp4v", ".mp4"), ("MJPG", ".avi"))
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
        first = check_frame(next(it), 0, path, None)
    except StopIteration:
        raise ValueError(f"{path}: no frames to write") from None
    h, w = first.shape[:2]
    if w % 2 or h % 2:
        raise ValueError(f"{path}: frame size {w}x{h} must be even in both dimensions for video encoding")
    tmp = temp_path(path, suffix=".tmp" + path.suffix)  # OpenCV picks the container by the extension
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
            writer.write(check_frame(frame, n, path, first.shape))
            n += 1
        writer.release()
        if faststart and path.suffix.lower() in _MP4_SUFFIXES:
            mp4_faststart(tmp)
        move_into_place(tmp, path)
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

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as out:
                for k, (kind, pos, _, size) in enumerate(boxes):
                    if k == at:
                        out.write(moov)
                    if kind == b"moov":
                        continue
                    f.seek(pos)
                    _copy_range(f, out, size)
                if at >= len(boxes):
                    out.write(moov)

        write_atomic(path, write)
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


__all__ = [  # with the frame store's API, which callers have always imported from here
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
