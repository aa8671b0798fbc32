"""The camera frame store: the frames CSV of a recorded video and the frame-shard store of the `frames` stage.

A drive's camera is `front.mp4` plus `front.frames.csv` (`frame,t_ns`: one row per encoded frame, t_ns
int64 UTC epoch nanoseconds): `write_frame_index` / `read_frame_index`. For training, decoded frames are
resized (cv2.INTER_AREA) and stored as uint8 BGR arrays [N, H, W, 3] in a few large .npy shards plus
`index.parquet` (frame -> shard, offset, t_ns), read back memory-mapped: never one file per frame
(`write_frame_shards`, `open_frame_shards` / `FrameShards`, `ShardIndex`).

Video decoding and encoding are in `pipeline.video.codec` (which imports this module, never the other way
round): a stage that needs only the frame times, like the timeline, does not depend on the codecs.
"""

from __future__ import annotations

import json
import os
import re
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.core.atomic import move_into_place, temp_path, write_atomic
from pipeline.core.startup import lazy_import

pl = lazy_import("polars")  # on first use: a stage process imports this module before its work
pq = lazy_import("pyarrow.parquet")

cv2 = lazy_import("cv2")  # on first use (resizing shards): reading a frames CSV needs no OpenCV

FRAME_INDEX_COLUMNS = ("frame", "t_ns")
SHARD_NAME = "frames-{:05d}.npy"
SHARD_RE = re.compile(r"^frames-(\d{5})\.npy$")
INDEX_NAME = "index.parquet"
SHARDS_FORMAT = "n2c.frame_shards/1"
_META_KEY = b"n2c.frame_shards"


def check_frame(frame: object, k: int, path: Path, shape: tuple[int, ...] | None) -> np.ndarray:
    """`frame` (frame `k` of `path`) if it is a uint8 BGR array [H, W, 3] (of `shape`, if given);
    a ValueError naming the file and frame otherwise."""
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        got = f"{frame.dtype} {frame.shape}" if isinstance(frame, np.ndarray) else type(frame).__name__
        raise ValueError(f"{path}: frame {k} must be a uint8 BGR array [H, W, 3], got {got}")
    if shape is not None and frame.shape != shape:
        raise ValueError(f"{path}: frame {k} has shape {frame.shape}, the video's frames are {shape}")
    return frame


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
        self.tmp = temp_path(path)
        self.cap, self.hw = cap, hw
        try:
            self.mm = np.lib.format.open_memmap(self.tmp, mode="w+", dtype=np.uint8, shape=(cap, *hw, 3))
        except BaseException:
            self.tmp.unlink(missing_ok=True)
            raise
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
        move_into_place(self.tmp, self.path)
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
            check_frame(frame, idx, root, None)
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


__all__ = [
    "FrameShards",
    "ShardIndex",
    "check_frame",
    "open_frame_shards",
    "read_frame_index",
    "write_frame_index",
    "write_frame_shards",
]
