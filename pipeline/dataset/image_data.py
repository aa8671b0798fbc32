"""Image samples for the paper's image CNN (section IV): camera frames paired with timeline targets.

`image_samples` joins each drive's timeline (data/timeline/<ds>/drive=<d>/part.parquet) to its frame
shards (data/frames/<ds>/drive=<d>/): one sample per camera frame, labelled with the timeline row that
carries it (the row nearest the frame's own time when several do), targets in SI units (m/s, rad).
A drive without a camera (the `camera_frames` stage wrote only `video_report.json` with
`"camera": false`) contributes no samples and is listed in `ImageSamples.no_camera`.

Frames are stored BGR (OpenCV; the index metadata says `"colour": "BGR"`) and are converted to RGB
here, once per batch: everything this module hands out is RGB.

`ImageBatches` yields float32 [B, 3, H, W] batches in [0, 1]; an epoch's order and augmentation draws
come from `np.random.default_rng([seed, epoch])` only, so a resumed training replays them exactly.
`AugmentConfig` holds the paper's augmentation (brightness 0.2, rotation 20 deg, shear 0.15, horizontal
flip), and `time_block_split` carves a validation set out of the training drives by time blocks with a
guard gap (also used for the controller's windows).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import torch
import torch.nn.functional as F

from pipeline.dataset.norm import NORM_VERSION, apply_norm, feature_stats
from pipeline.dataset.splits import time_block_split  # noqa: F401  (re-exported)
from pipeline.video.frame_store import INDEX_NAME, FrameShards, open_frame_shards

NS_PER_S = 1_000_000_000
STEER_TARGET = "steer_rad"
VIDEO_REPORT = "video_report.json"
_STATS_CHUNK = 64  # frames per read in image_stats


# --------------------------------------------------------------------------------------------- samples


@dataclass(frozen=True)
class DriveCounts:
    """What one drive gave: timeline rows, rows with a frame, of those with finite targets, distinct
    frames among them, samples kept after `frame_stride`; `camera` False for a drive without one."""

    rows: int
    with_frame: int
    finite: int
    unique_frames: int
    kept: int
    camera: bool


@dataclass(frozen=True)
class ImageSamples:
    """One row per camera frame: columns as numpy arrays (drive-sorted, time-ordered within a drive)."""

    drive: np.ndarray  # str
    frame: np.ndarray  # int64 camera frame index
    t_ns: np.ndarray  # int64 UTC ns of the timeline row the targets come from
    segment: np.ndarray  # int32 timeline segment (-1 where null)
    Y: np.ndarray  # float32 [n, len(targets)], physical units
    targets: tuple[str, ...]
    shards: dict[str, FrameShards]  # drive -> its frames (drives with a camera only)
    counts: dict[str, DriveCounts] = field(default_factory=dict)
    frame_lag: int = 0  # > 0: each sample is frame t and frame t - frame_lag (two-frame nets)

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def no_camera(self) -> tuple[str, ...]:
        """Drives asked for that have no camera (and so contribute no samples)."""
        return tuple(d for d, c in self.counts.items() if not c.camera)

    @property
    def image_hw(self) -> tuple[int, int]:
        """(H, W) of the stored frames in pixels (the same for every drive)."""
        if not self.shards:
            raise ValueError("no drive with a camera: no image size")
        s = next(iter(self.shards.values()))
        return s.height, s.width


def _has_no_camera_marker(frames_dir: Path) -> bool:
    report = frames_dir / VIDEO_REPORT
    if (frames_dir / INDEX_NAME).is_file() or not report.is_file():
        return False
    try:
        return json.loads(report.read_text(encoding="utf-8")).get("camera") is False
    except (json.JSONDecodeError, AttributeError):
        return False


def _is_bgr(shards: FrameShards) -> bool:
    colour = str(shards.meta.get("colour", "BGR")).upper()
    if colour not in ("BGR", "RGB"):
        raise ValueError(f"{shards.root}: unsupported colour order {colour!r} (expected BGR or RGB)")
    return colour == "BGR"


def _dedupe_nearest(frame: np.ndarray, t_ns: np.ndarray, frame_t: np.ndarray) -> np.ndarray:
    """Row positions keeping one row per frame: the one nearest the frame's time (-1: unknown, then the
    earliest row), ties to the earlier row; returned in frame order."""
    dist = np.where(frame_t >= 0, np.abs(t_ns - frame_t), 0)
    order = np.lexsort((t_ns, dist, frame))
    _, first = np.unique(frame[order], return_index=True)
    return order[first]


def image_samples(
    timeline_root: str | Path,
    frames_root: str | Path,
    drives: Sequence[str],
    targets: Sequence[str] = ("speed_mps", "steer_rad"),
    *,
    frame_stride: int = 1,
    frame_lag: int = 0,
) -> ImageSamples:
    """Samples (one per camera frame with finite targets) of `drives` (sorted), every `frame_stride`-th
    frame per drive kept. With `frame_lag` > 0 a sample is frame t with frame t - frame_lag (the
    two-frame nets), and frames without that earlier frame in the shards are left out. Raises naming the
    path: missing timeline / frames dir / target columns, or timeline frame ids the shards do not hold."""
    if frame_stride < 1 or frame_lag < 0:
        raise ValueError(f"frame_stride must be >= 1 and frame_lag >= 0, got {frame_stride}, {frame_lag}")
    targets = tuple(targets)
    if not targets:
        raise ValueError("targets must name at least one timeline column")
    timeline_root, frames_root = Path(timeline_root), Path(frames_root)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("drive", "frame", "t_ns", "segment", "Y")}
    shards: dict[str, FrameShards] = {}
    counts: dict[str, DriveCounts] = {}
    hw: tuple[tuple[int, int], Path] | None = None
    for d in sorted(set(drives)):
        tl_path = timeline_root / f"drive={d}" / "part.parquet"
        fr_dir = frames_root / f"drive={d}"
        if not tl_path.is_file():
            raise FileNotFoundError(f"{tl_path}: timeline of drive {d!r} not found")
        if not fr_dir.is_dir():
            raise FileNotFoundError(f"{fr_dir}: camera frames directory of drive {d!r} not found")
        schema = pl.read_parquet_schema(tl_path)
        missing = [c for c in ("t_ns", "segment", "frame", *targets) if c not in schema]
        if missing:
            raise ValueError(f"{tl_path}: timeline lacks column(s) {missing}; it has {list(schema)}")
        tl = pl.read_parquet(tl_path, columns=["t_ns", "segment", "frame", *targets])
        n_rows = len(tl)
        if _has_no_camera_marker(fr_dir):
            counts[d] = DriveCounts(n_rows, 0, 0, 0, 0, camera=False)
            continue
        sh = open_frame_shards(fr_dir)
        _is_bgr(sh)
        if hw is None:
            hw = ((sh.height, sh.width), fr_dir)
        elif hw[0] != (sh.height, sh.width):
            raise ValueError(f"{fr_dir}: frames are {sh.height}x{sh.width} (HxW), {hw[1]} holds "
                             f"{hw[0][0]}x{hw[0][1]}; all drives must share one frame size")
        has_frame = tl.filter(pl.col("frame").is_not_null())
        all_frames = has_frame["frame"].to_numpy().astype(np.int64)
        absent = ~np.isin(all_frames, sh.frames)
        if absent.any():
            bad = np.unique(all_frames[absent])
            raise ValueError(f"{tl_path}: {len(bad)} frame id(s) not in the shards of {fr_dir}: "
                             f"{bad[:5].tolist()}{' ...' if len(bad) > 5 else ''}")
        finite = pl.all_horizontal([pl.col(c).cast(pl.Float64).is_finite().fill_null(False) for c in targets])
        ok = has_frame.filter(finite)
        if frame_lag:
            ok = ok.filter((pl.col("frame") - frame_lag).is_in(sh.frames.tolist()))
        frame = ok["frame"].to_numpy().astype(np.int64)
        t_ns = ok["t_ns"].to_numpy().astype(np.int64)
        pos = _dedupe_nearest(frame, t_ns, sh.t_ns(frame) if len(frame) else frame)
        pos = pos[::frame_stride]
        shards[d] = sh
        counts[d] = DriveCounts(n_rows, len(has_frame), len(ok), int(len(np.unique(frame))), len(pos), True)
        cols["drive"].append(np.full(len(pos), d, dtype=object))
        cols["frame"].append(frame[pos])
        cols["t_ns"].append(t_ns[pos])
        cols["segment"].append(ok["segment"].fill_null(-1).to_numpy().astype(np.int32)[pos])
        cols["Y"].append(ok.select(targets).to_numpy().astype(np.float32)[pos].reshape(-1, len(targets)))
    if cols["frame"]:
        out = {k: np.concatenate(v) for k, v in cols.items()}
        drive = out["drive"].astype(str)
    else:
        out = {"frame": np.zeros(0, np.int64), "t_ns": np.zeros(0, np.int64),
               "segment": np.zeros(0, np.int32), "Y": np.zeros((0, len(targets)), np.float32)}
        drive = np.zeros(0, dtype=str)
    return ImageSamples(drive, out["frame"], out["t_ns"], out["segment"], out["Y"], targets, shards, counts,
                        frame_lag=int(frame_lag))


def earlier_frames(shards: FrameShards, frames: np.ndarray, frame_lag: int) -> np.ndarray:
    """The frame `frame_lag` before each of `frames` (stored ones), or where that one is not stored (a
    drive's first frames), the earliest stored frame after it: a two-frame net then sees less motion."""
    stored = shards.frames
    return stored[np.searchsorted(stored, np.asarray(frames, dtype=np.int64) - frame_lag)]


def _rgb_stack(shards: FrameShards, frames: np.ndarray, frame_lag: int) -> np.ndarray:
    """uint8 [k, H, W, 3] RGB of `frames` of one drive; with frame_lag > 0, [k, H, W, 6]: each frame's
    RGB, then that of its earlier frame (earlier_frames)."""
    frames = np.asarray(frames, dtype=np.int64)
    ids = np.concatenate([frames, earlier_frames(shards, frames, frame_lag)]) if frame_lag else frames
    imgs = shards.get(ids)
    if _is_bgr(shards):
        imgs = imgs[..., ::-1]
    return np.concatenate([imgs[:len(frames)], imgs[len(frames):]], axis=3) if frame_lag else imgs


def load_rgb(samples: ImageSamples, idx: np.ndarray) -> np.ndarray:
    """uint8 RGB frames [k, H, W, 3] of samples `idx` (in that order; [k, H, W, 6] with a frame lag:
    frame t's RGB, then frame t - lag's); one shard read per drive."""
    idx = np.asarray(idx, dtype=np.int64)
    h, w = samples.image_hw
    out = np.empty((len(idx), h, w, 6 if samples.frame_lag else 3), dtype=np.uint8)
    drv = samples.drive[idx]
    for d in np.unique(drv).tolist():
        sel = np.flatnonzero(drv == d)
        out[sel] = _rgb_stack(samples.shards[d], samples.frame[idx[sel]], samples.frame_lag)
    return out


def frames_input(shards: FrameShards, frames: np.ndarray, frame_lag: int = 0) -> torch.Tensor:
    """Stored frames of one drive -> the image nets' input: float32 RGB [k, 3, H, W] in [0, 1] ([k, 6, H,
    W] with `frame_lag` > 0: frame t, then frame t - frame_lag, see earlier_frames)."""
    return to_tensor(_rgb_stack(shards, frames, int(frame_lag)))


def to_tensor(rgb: np.ndarray) -> torch.Tensor:
    """uint8 [B, H, W, C] -> float32 [B, C, H, W] in [0, 1] (one casting copy, then an in-place divide)."""
    u8 = torch.from_numpy(np.ascontiguousarray(rgb)).permute(0, 3, 1, 2)
    x = torch.empty(u8.shape, dtype=torch.float32)
    x.copy_(u8)
    return x.div_(255.0)


# ------------------------------------------------------------------------------------------ statistics


def image_stats(
    samples: ImageSamples, max_frames: int = 2000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and population std [3] of RGB in [0, 1] over at most `max_frames` evenly spaced
    samples (offset within the spacing drawn from `seed`; all samples when max_frames >= n).

    Exact: per-channel histograms of the uint8 values (integer counts), moments in float64.
    """
    n = len(samples)
    if n == 0:
        raise ValueError("image_stats: no samples")
    if max_frames < 1:
        raise ValueError(f"max_frames must be >= 1, got {max_frames}")
    if max_frames >= n:
        idx = np.arange(n)
    else:
        u = np.random.default_rng(seed).random()
        idx = np.unique(np.floor((np.arange(max_frames) + u) * (n / max_frames)).astype(np.int64))
    hist = np.zeros(3 * 256, dtype=np.int64)
    shift = np.array([0, 256, 512], dtype=np.int16)
    for i in range(0, len(idx), _STATS_CHUNK):
        rgb = load_rgb(samples, idx[i:i + _STATS_CHUNK])
        hist += np.bincount((rgb.reshape(-1, 3) + shift).ravel(), minlength=3 * 256)
    hist = hist.reshape(3, 256).astype(np.float64)
    v = np.arange(256, dtype=np.float64) / 255.0
    total = hist.sum(axis=1)
    mean = hist @ v / total
    var = (hist * (v[None, :] - mean[:, None]) ** 2).sum(axis=1) / total
    return mean, np.sqrt(var)


def target_norm(Y: np.ndarray, names: Sequence[str]) -> dict[str, Any]:
    """Mean / population std per target in pipeline.timeline.channels' norm format ({"targets": {name: {mean,
    std}}}), applied with apply_norm(.., part="targets") and undone with invert_norm."""
    Y = np.asarray(Y)
    if Y.ndim != 2 or Y.shape[1] != len(names):
        raise ValueError(f"Y must be [n, {len(names)}] for targets {list(names)}, got {Y.shape}")
    return {"version": NORM_VERSION, "targets": feature_stats(Y, list(names))}


# ---------------------------------------------------------------------------------------- augmentation


@dataclass(frozen=True)
class AugmentConfig:
    """The paper's training augmentation (section IV), each part switchable (0 / False = off).

    brightness   multiply by U(1 - b, 1 + b), clip to [0, 1]
    rotation_deg rotate by U(-r, r) degrees about the image centre (in pixel space, so no aspect skew)
    shear        horizontal shear by an angle U(-s, s) in rad (x' = x + tan(angle) * y). The paper writes
                 "0.15 degrees", which would be invisible; 0.15 is Keras' shear_range of that time (rad)
    hflip        mirror left-right with probability flip_prob; a mirrored image's steer_rad is negated
    Rotation and shear are one bilinear warp (affine_grid + grid_sample) with zero padding: the corners
    the warp uncovers are black (no data), not smeared edge pixels.
    """

    brightness: float = 0.2
    rotation_deg: float = 20.0
    shear: float = 0.15
    hflip: bool = True
    flip_prob: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.brightness < 1.0:
            raise ValueError(f"brightness must be in [0, 1), got {self.brightness}")
        if self.rotation_deg < 0 or self.shear < 0 or self.shear >= math.pi / 2:
            raise ValueError(f"rotation_deg must be >= 0 and shear in [0, pi/2) rad, got "
                             f"{self.rotation_deg}, {self.shear}")
        if not 0.0 <= self.flip_prob <= 1.0:
            raise ValueError(f"flip_prob must be in [0, 1], got {self.flip_prob}")


def affine_warp(x: torch.Tensor, angle_rad: np.ndarray, shear_rad: np.ndarray) -> torch.Tensor:
    """Rotate each image of x [B, C, H, W] by angle_rad[b] (counter-clockwise on screen) after a
    horizontal shear by shear_rad[b], about the centre; bilinear, zero padding. Images with both zero
    are copied exactly (a float32 identity grid would be off by ~1e-7 px per pixel of width)."""
    a = np.asarray(angle_rad, dtype=np.float64).reshape(x.shape[0])
    s = np.asarray(shear_rad, dtype=np.float64).reshape(x.shape[0])
    moved = (a != 0) | (s != 0)
    out = x.clone()
    if moved.any():
        sel = torch.from_numpy(moved)
        out[sel] = _warp(x[sel], a[moved], np.tan(s[moved]))
    return out


def _warp(x: torch.Tensor, a: np.ndarray, s: np.ndarray) -> torch.Tensor:
    """The warp of `affine_warp`: angles `a` in rad, horizontal shear factors `s` (tan of the angle)."""
    b, _, h, w = x.shape
    # forward map in centred pixel coords (y down): M = R @ Sh; grid_sample needs the inverse map
    # output -> input, in normalised coords n = p / (W/2, H/2): theta = S^-1 Sh^-1 R^-1 S.
    c, sn = np.cos(a), np.sin(a)
    r_inv = np.stack([np.stack([c, -sn], -1), np.stack([sn, c], -1)], -2)  # inverse of [[c, s], [-s, c]]
    sh_inv = np.zeros((b, 2, 2))
    sh_inv[:, 0, 0] = sh_inv[:, 1, 1] = 1.0
    sh_inv[:, 0, 1] = -s
    scale = np.array([w / 2.0, h / 2.0])
    m = sh_inv @ r_inv * scale[None, None, :] / scale[None, :, None]
    theta = torch.from_numpy(np.concatenate([m, np.zeros((b, 2, 1))], axis=2).astype(np.float32))
    grid = F.affine_grid(theta, [b, x.shape[1], h, w], align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def augment_batch(
    x: torch.Tensor,
    y: np.ndarray,
    rng: np.random.Generator,
    cfg: AugmentConfig,
    steer_index: int | None,
) -> tuple[torch.Tensor, np.ndarray]:
    """Augmented copies of x [B, 3, H, W] in [0, 1] and targets y [B, T] (physical units; column
    `steer_index` negated on flipped images). Inputs are not modified. Always draws 4 * B numbers from
    rng (flip, brightness, angle, shear), whatever is switched off, so switching one part off does
    not change the others' draws."""
    n = x.shape[0]
    flip_u, bright_u, angle_u, shear_u = (rng.random(n) for _ in range(4))
    y = np.array(y, dtype=np.float32, copy=True)
    out = x
    if cfg.hflip and n:
        flip = flip_u < cfg.flip_prob
        if flip.any():
            mask = torch.from_numpy(flip)
            out = out.clone()
            out[mask] = torch.flip(out[mask], dims=[3])
            if steer_index is not None:
                y[flip, steer_index] = -y[flip, steer_index]
    if (cfg.rotation_deg > 0 or cfg.shear > 0) and n:
        angle = np.deg2rad(cfg.rotation_deg) * (2.0 * angle_u - 1.0)
        shear = cfg.shear * (2.0 * shear_u - 1.0)
        out = affine_warp(out, angle, shear)
    if cfg.brightness > 0 and n:
        factor = 1.0 + cfg.brightness * (2.0 * bright_u - 1.0)
        out = (out * torch.from_numpy(factor.astype(np.float32)).view(-1, 1, 1, 1)).clamp_(0.0, 1.0)
    if out is x:
        out = x.clone()
    return out, y


# --------------------------------------------------------------------------------------------- batches


class ImageBatches:
    """Deterministic batches over `samples[indices]`: `epoch(e)` is a pure function of (seed, e).

    Yields (x float32 [B, 3, H, W] RGB in [0, 1], y float32 [B, T]); y is standardised with
    `target_norm` (features' format) when given, after augmentation (steer sign flip in rad first).
    The last batch may be short; `drop_last` leaves it out (for training batch-norm nets: a batch of a
    few frames gives noisy batch statistics, one of a single frame none at all). With `shuffle` the
    left-out frames differ from epoch to epoch, so none is left out of training for good.
    """

    def __init__(
        self,
        samples: ImageSamples,
        indices: np.ndarray | Sequence[int],
        batch_size: int,
        *,
        shuffle: bool,
        seed: int,
        augment: AugmentConfig | None,
        target_norm: Mapping[str, Any] | None,
        drop_last: bool = False,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.samples = samples
        self.indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        if len(self.indices) and (self.indices.min() < 0 or self.indices.max() >= len(samples)):
            raise IndexError(f"indices must lie in [0, {len(samples)})")
        self.batch_size, self.shuffle, self.seed = batch_size, shuffle, seed
        self.augment, self.target_norm, self.drop_last = augment, target_norm, bool(drop_last)
        if target_norm is not None and list(target_norm["targets"]) != list(samples.targets):
            raise ValueError(f"target_norm is for targets {list(target_norm['targets'])}, the samples "
                             f"have {list(samples.targets)}")
        self.steer_index = samples.targets.index(STEER_TARGET) if STEER_TARGET in samples.targets else None

    def __len__(self) -> int:
        if self.drop_last:
            return len(self.indices) // self.batch_size
        return -(-len(self.indices) // self.batch_size)

    @property
    def n_frames(self) -> int:
        """Frames an epoch yields (all of `indices` unless `drop_last` leaves a short batch out)."""
        return len(self) * self.batch_size if self.drop_last else len(self.indices)

    def order(self, epoch: int) -> np.ndarray:
        """The sample indices of `epoch` in the order they are batched."""
        return self._order(np.random.default_rng([self.seed, epoch]))

    def _order(self, rng: np.random.Generator) -> np.ndarray:
        return rng.permutation(self.indices) if self.shuffle else self.indices

    def epoch(self, epoch: int) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """Batches of one epoch; the order and augmentation draws come from default_rng([seed, epoch])."""
        rng = np.random.default_rng([self.seed, epoch])
        order = self._order(rng)
        stop = len(self) * self.batch_size if self.drop_last else len(order)
        for i in range(0, stop, self.batch_size):
            idx = order[i:i + self.batch_size]
            x = to_tensor(load_rgb(self.samples, idx))
            y = self.samples.Y[idx].astype(np.float32, copy=True)
            if self.augment is not None:
                x, y = augment_batch(x, y, rng, self.augment, self.steer_index)
            if self.target_norm is not None:
                y = apply_norm(y, self.target_norm, "targets", inplace=True)
            yield x, torch.from_numpy(y)


__all__ = [
    "AugmentConfig",
    "DriveCounts",
    "ImageBatches",
    "ImageSamples",
    "affine_warp",
    "augment_batch",
    "earlier_frames",
    "frames_input",
    "image_samples",
    "image_stats",
    "load_rgb",
    "target_norm",
    "time_block_split",
    "to_tensor",
]
