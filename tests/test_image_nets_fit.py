"""The image nets can learn what a frame shows, with the smoke profile's own settings (params.yaml).

Synthetic cameras with an analytic truth:
- steering: a bright vertical line on grey whose column is the steering angle (odd under a mirror, as
  the hflip augmentation assumes). The smoke VisionNet, trained a few epochs, must beat the zero
  predictor by a wide margin on a held-out drive: the architecture can fit where the road is.
- speed: a random stripe texture that slides sideways by `speed` pixels per camera frame. One frame is a
  texture at a random phase, whatever the speed; two frames `frame_lag` apart show the shift. The
  two-frame net (vision2) must beat the mean predictor by a wide margin and the one-frame net must not.
And the smoke augmentation keeps every label true: a mirror negates the steering angle, nothing rotates
or shears the frame (that would change the road's apparent heading and leave the label as it was).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch
import yaml

from pipeline import models
from pipeline.dataset.image_data import AugmentConfig, augment_batch
from pipeline.evaluate.metrics import error_metrics
from pipeline.evaluate.predict import predict_image
from pipeline.learn.jobs import train_image
from pipeline.video.frame_store import open_frame_shards
from tests.test_train_image import write_drive

ROOT = Path(__file__).resolve().parents[1]
TARGETS = ["speed_mps", "steer_rad"]
LAG = 2  # vision2's frame_lag in the texture test


def smoke_vision() -> dict:
    """params.yaml's train.vision (the smoke profile)."""
    with open(ROOT / "params.yaml", encoding="utf-8") as fh:
        return yaml.safe_load(fh)["train"]["vision"]


def line_drive(root: Path, name: str, n: int, seed: int, hw: tuple[int, int]) -> None:
    """Grey frames with a white line 3 px wide at a random column; steer 0.6 rad * (centre - W/2) / (W/2)."""
    h, w = hw
    rng = np.random.default_rng(seed)
    col = rng.integers(0, w - 3, n)
    imgs = np.full((n, h, w, 3), 90, np.uint8)
    for i, c in enumerate(col):  # test data only
        imgs[i, :, c:c + 3] = 255
    steer = 0.6 * ((col + 1.5) - w / 2) / (w / 2)
    write_drive(root, name, imgs, rng.uniform(5.0, 10.0, n), steer)


def texture_drive(root: Path, name: str, n: int, seed: int, hw: tuple[int, int]) -> np.ndarray:
    """A stripe texture sliding sideways by a speed in px per frame (U(0, 2), held for 4 frames); the speed
    label of frame t is its mean over frames t - LAG + 1 .. t. Returns the labels."""
    h, w = hw
    rng = np.random.default_rng(seed)
    period = 64
    # one stripe pattern for every drive (as a road's dashes), 4 px stripes
    pattern = np.repeat(np.random.default_rng(0).integers(0, 2, period // 4), 4) * 160 + 50
    speed = np.repeat(rng.uniform(0.0, 2.0, -(-n // 4)), 4)[:n]
    offset = np.cumsum(speed) + rng.uniform(0, period)  # frame k's texture: shifted by the speeds so far
    x = np.arange(w)
    # linear interpolation of the periodic pattern at x + offset (sub-pixel shifts)
    u = (x[None, :] + offset[:, None]) % period
    i0 = np.floor(u).astype(int)
    frac = u - i0
    row = (1 - frac) * pattern[i0] + frac * pattern[(i0 + 1) % period]
    imgs = np.repeat(np.repeat(row[:, None, :, None], h, axis=1), 3, axis=3).round().astype(np.uint8)
    # the label: the shift over the last LAG frames per frame (exactly what two frames LAG apart show)
    label = np.concatenate([speed[:LAG], (offset[LAG:] - offset[:-LAG]) / LAG])
    write_drive(root, name, imgs, label, np.zeros(n))
    return label


def _params(net: str, cfg: dict, **vision) -> dict:
    """The smoke profile's train.vision with the synthetic drives' sizes and a few epochs."""
    v = smoke_vision()
    v.update({"epochs": 6, "patience": None, "frame_stride": 1,
              "validation": {"block_s": 2.0, "val_every": 5, "gap_s": 0.1}, **vision})
    v["net"] = {net: cfg}
    return {"seed": 0, "threads": 1, "device": "cpu", "vision": v}


def _fit(root: Path, net: str, cfg: dict, **vision) -> pl.DataFrame:
    """Train `net` on drives a, b; its predictions on the held-out drive `test`."""
    out = root / f"{net}.pt"
    torch.set_num_threads(1)
    train_image(root / "timeline", root / "frames", out, dataset="syn", net=net, train_drives=["a", "b"],
                params=_params(net, cfg, **vision), live_dir=None, checkpoint=str(out) + ".ckpt",
                validation_out=root / f"{net}.val.parquet")
    tl = pl.read_parquet(root / "timeline" / "drive=test" / "part.parquet")
    return predict_image(models.load(out), tl, open_frame_shards(root / "frames" / "drive=test"))


def _rmse(pred: pl.DataFrame, target: str, value: float | None = None) -> float:
    """The net's RMSE on `target`, or a constant predictor's (`value`)."""
    if value is not None:
        pred = pred.with_columns(pl.lit(value).alias(f"{target}_pred"))
    return error_metrics(pred, [target])[target]["rmse"]


def test_smoke_augmentation_keeps_labels_true():
    """params.yaml: no rotation, no shear; a frame comes back either as itself or mirrored (times a
    brightness factor), its steering angle negated exactly when mirrored, its speed untouched."""
    a = smoke_vision()["augment"]
    assert a["rotation_deg"] == 0 and a["shear"] == 0
    cfg = AugmentConfig(**{k: v for k, v in a.items() if k != "enabled"})
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.uniform(0.2, 0.8, (64, 3, 6, 10)).astype(np.float32))
    y = np.stack([rng.uniform(0, 20, 64), rng.uniform(-0.5, 0.5, 64)], axis=1).astype(np.float32)
    out, yo = augment_batch(x, y, np.random.default_rng(1), cfg, steer_index=1)
    mirrored = torch.flip(x, dims=[3])
    flipped = np.zeros(64, bool)
    for i in range(64):  # each frame: the same picture (or its mirror) under one brightness factor
        ratio = (out[i] / x[i]).flatten()
        ratio_m = (out[i] / mirrored[i]).flatten()
        same = float(ratio.max() - ratio.min()) < 1e-5
        flip = float(ratio_m.max() - ratio_m.min()) < 1e-5
        assert same != flip, i
        flipped[i] = flip
    assert 10 < flipped.sum() < 54  # about half are mirrored
    np.testing.assert_array_equal(yo[:, 0], y[:, 0])
    np.testing.assert_array_equal(yo[:, 1], np.where(flipped, -y[:, 1], y[:, 1]))


def test_smoke_vision_fits_where_the_line_is(tmp_path):
    """The smoke VisionNet (params.yaml's layout, at the synthetic frames' size) learns the line's column:
    held-out steering RMSE under 0.3x the zero predictor's."""
    hw = (16, 64)
    for name, n, seed in (("a", 200, 1), ("b", 150, 2), ("test", 150, 3)):
        line_drive(tmp_path, name, n, seed, hw)
    cfg = {**smoke_vision()["net"]["vision"], "input_hw": list(hw)}
    pred = _fit(tmp_path, "vision", cfg)
    net, zero = _rmse(pred, "steer_rad"), _rmse(pred, "steer_rad", 0.0)
    assert net < 0.3 * zero, (net, zero)


@pytest.fixture(scope="module")
def texture(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("texture")
    for name, n, seed in (("a", 320, 1), ("b", 240, 2), ("test", 240, 3)):
        texture_drive(root, name, n, seed, (8, 48))
    return root


def _texture_net(net: str, root: Path) -> tuple[float, float]:
    """(net's speed RMSE, the mean predictor's) on the held-out texture drive."""
    cfg = {"input_hw": [8, 48], "base_filters": 16, "n_modules": 2, "blocks_per_module": 1,
           "pool_hw": [1, 12], **({"frame_lag": LAG} if net == "vision2" else {})}
    # no mirror: it would reverse this texture's sideways motion (a road's forward motion stays forward)
    still = {"brightness": 0.0, "rotation_deg": 0.0, "shear": 0.0, "hflip": False}
    pred = _fit(root, net, cfg, augment=still, epochs=10, lr=0.003)
    mean = float(pl.read_parquet(root / f"{net}.val.parquet")["speed_mps_train_mean"][0])
    return _rmse(pred, "speed_mps"), _rmse(pred, "speed_mps", mean)


def test_two_frames_see_speed_one_frame_does_not(texture):
    """Speed is the texture's shift between frames: vision2 (frame t and t - 2) gets it, under 0.4x the
    mean predictor's RMSE; VisionNet on frame t alone cannot beat 0.8x (the truth: it is not in one frame)."""
    two, mean2 = _texture_net("vision2", texture)
    assert two < 0.4 * mean2, (two, mean2)
    one, mean1 = _texture_net("vision", texture)
    assert one > 0.8 * mean1, (one, mean1)


def test_two_frame_input_stacks_frame_t_then_t_minus_lag(tmp_path):
    """frames_input with a lag: channels 0-2 are frame t (RGB), 3-5 frame t - lag; a drive's first
    frames, with nothing that far back, take its first frame as the earlier one."""
    from pipeline.dataset.image_data import earlier_frames, frames_input, image_samples, load_rgb

    n = 10
    imgs = np.zeros((n, 4, 6, 3), np.uint8)
    imgs[..., 0] = (10 * np.arange(n))[:, None, None]  # BGR: blue channel = 10 * frame id
    write_drive(tmp_path, "a", imgs, np.arange(n, dtype=float), np.zeros(n))
    shards = open_frame_shards(tmp_path / "frames" / "drive=a")
    np.testing.assert_array_equal(earlier_frames(shards, np.arange(n), 3), [0, 0, 0, 0, 1, 2, 3, 4, 5, 6])
    x = frames_input(shards, np.array([5, 1]), frame_lag=3)
    assert x.shape == (2, 6, 4, 6)
    blue = x[:, [2, 5], 0, 0] * 255  # RGB order: blue is channel 2 of each frame
    torch.testing.assert_close(blue, torch.tensor([[50.0, 20.0], [10.0, 0.0]]))
    s = image_samples(tmp_path / "timeline", tmp_path / "frames", ["a"], TARGETS, frame_lag=3)
    assert s.frame.tolist() == [3, 4, 5, 6, 7, 8, 9]  # training samples: only true pairs
    rgb = load_rgb(s, np.array([0, 6]))
    assert rgb.shape == (2, 4, 6, 6) and rgb[:, 0, 0, [2, 5]].tolist() == [[30, 0], [90, 60]]


def test_validation_table_scores_the_net_and_the_constants_on_the_same_frames(tmp_path):
    """image_validation_table from a validation file with known errors: the net's RMSE, the zero and the
    mean predictor's, and their ratios."""
    from pipeline.report.build import image_validation_table

    speed = np.array([2.0, 4.0, 6.0, 8.0])
    steer = np.array([0.3, -0.3, 0.3, -0.3])
    df = pl.DataFrame({"drive": ["a"] * 4, "t_ns": np.arange(4), "frame": np.arange(4),
                       "speed_mps": speed, "speed_mps_pred": speed + 1.0, "speed_mps_train_mean": [3.0] * 4,
                       "steer_rad": steer, "steer_rad_pred": steer * 0.5, "steer_rad_train_mean": [0.1] * 4})
    (tmp_path / "kia").mkdir()
    df.write_parquet(tmp_path / "kia" / "vision.parquet")
    t = image_validation_table(tmp_path, ["kia", "udacity"])
    mean_speed = float(np.sqrt(np.mean((speed - 3.0) ** 2)))
    assert t["kia.vision.rmse.speed_mps"] == pytest.approx(1.0)
    assert t["kia.vision.rmse_mean.speed_mps"] == pytest.approx(mean_speed)
    assert t["kia.vision.vs_mean.speed_mps"] == pytest.approx(1.0 / mean_speed)
    assert t["kia.vision.rmse_zero.steer_rad"] == pytest.approx(0.3)
    assert t["kia.vision.rmse.steer_rad"] == pytest.approx(0.15)
    assert t["kia.vision.vs_zero.steer_rad"] == pytest.approx(0.5)
    assert t["kia.vision.rmse_zero.speed_mps"] == pytest.approx(float(np.sqrt(np.mean(speed ** 2))))
    assert not any(k.startswith("udacity") for k in t)
