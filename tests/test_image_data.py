"""Image samples, batches, augmentation and the time-block split on tiny synthetic timelines and shards.

Each stored frame encodes its id: BGR pixel (id % 251, 7, 200), so a batch's RGB content names the frame
it came from and shows the BGR -> RGB conversion."""

from __future__ import annotations

import json
import math

import numpy as np
import polars as pl
import pytest
import torch

from pipeline.dataset import image_data as I
from pipeline.dataset.norm import apply_norm, invert_norm
from pipeline.video.frame_store import write_frame_shards

H, W = 6, 8
T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def frame_img(fid: int) -> np.ndarray:
    img = np.empty((H, W, 3), np.uint8)
    img[..., 0], img[..., 1], img[..., 2] = fid % 251, 7, 200
    return img


def make_drive(root, name, frame_ids, *, rows=None, camera=True, nan_rows=(), extra_frames=()):
    """A timeline at 20 ms rows and frames every 50 ms; a row carries the frame within 20 ms of it
    (so most frames sit on two rows). Returns the timeline DataFrame."""
    frame_ids = np.asarray(frame_ids, np.int64)
    ft = T0 + 50 * MS * np.arange(len(frame_ids))
    n = rows if rows is not None else int(50 * len(frame_ids) / 20) + 1
    t = T0 + 20 * MS * np.arange(n)
    frame = np.full(n, -1, np.int64)
    if camera:
        k = np.clip(np.searchsorted(ft, t), 1, len(ft) - 1)
        near = np.where(np.abs(t - ft[k - 1]) <= np.abs(ft[k] - t), k - 1, k)
        close = np.abs(t - ft[near]) <= 20 * MS
        frame[close] = frame_ids[near[close]]
    for r, f in extra_frames:
        frame[r] = f
    speed = 1.0 + 0.01 * np.arange(n)
    steer = 0.001 * np.arange(n) - 0.05
    speed[list(nan_rows)] = np.nan
    tl = pl.DataFrame({
        "t_ns": t, "segment": np.zeros(n, np.int32), "speed_mps": speed, "steer_rad": steer,
        "frame": pl.Series(frame).replace(-1, None),
    })
    (root / "timeline" / f"drive={name}").mkdir(parents=True)
    tl.write_parquet(root / "timeline" / f"drive={name}" / "part.parquet")
    fdir = root / "frames" / f"drive={name}"
    if camera:
        write_frame_shards(((int(f), frame_img(int(f))) for f in frame_ids), fdir, shard_frames=8,
                           frame_times=pl.DataFrame({"frame": frame_ids, "t_ns": ft}))
    else:
        fdir.mkdir(parents=True)
        (fdir / "video_report.json").write_text(json.dumps({"camera": False, "note": "no front.mp4"}))
    return tl, dict(zip(frame_ids.tolist(), ft.tolist(), strict=True))


def expected(tl, ftimes):
    """Per frame (ascending): the row with finite targets nearest the frame's time (earlier on ties)."""
    out = []
    for f in sorted(ftimes):
        rows = [r for r in tl.iter_rows(named=True) if r["frame"] == f
                and math.isfinite(r["speed_mps"]) and math.isfinite(r["steer_rad"])]
        if rows:
            best = min(rows, key=lambda r: (abs(r["t_ns"] - ftimes[f]), r["t_ns"]))
            out.append((f, best["t_ns"], best["speed_mps"], best["steer_rad"]))
    return out


@pytest.fixture
def dataset(tmp_path):
    a = make_drive(tmp_path, "a", np.arange(100, 130), nan_rows=(0, 1, 10))
    b = make_drive(tmp_path, "b", np.arange(0, 20) * 3)
    make_drive(tmp_path, "c", [], rows=40, camera=False)
    return tmp_path, {"a": a, "b": b}


def test_samples_join_dedupe_counts_and_content(dataset):
    root, drives = dataset
    s = I.image_samples(root / "timeline", root / "frames", ["c", "b", "a"])
    want = [(d, *e) for d in ("a", "b") for e in expected(*drives[d])]
    assert len(s) == len(want) == 30 + 20 - 1  # frame 100 sits only on rows 0, 1 (NaN speed)
    assert s.drive.tolist() == [w[0] for w in want]
    assert s.frame.tolist() == [w[1] for w in want]
    assert s.t_ns.tolist() == [w[2] for w in want]
    np.testing.assert_allclose(s.Y, np.array([w[3:] for w in want], np.float32))
    assert s.Y.dtype == np.float32 and s.frame.dtype == np.int64 and s.t_ns.dtype == np.int64
    # duplicates removed: the timelines carry most frames on two rows
    assert drives["a"][0]["frame"].drop_nulls().len() > s.counts["a"].unique_frames
    assert len(np.unique(s.frame[s.drive == "a"])) == (s.drive == "a").sum()
    assert s.no_camera == ("c",) and s.counts["c"].kept == 0 and s.counts["c"].rows == 40
    assert s.counts["a"].kept == 29 and s.counts["b"].kept == 20
    assert s.counts["a"].with_frame == drives["a"][0]["frame"].drop_nulls().len()
    assert set(s.shards) == {"a", "b"} and s.image_hw == (H, W)
    # the pixels of each batch row are the frame's own, in RGB
    x, _ = next(I.ImageBatches(s, np.arange(len(s)), len(s), shuffle=False, seed=0, augment=None,
                               target_norm=None).epoch(0))
    assert x.shape == (len(s), 3, H, W) and x.dtype == torch.float32
    got_id = torch.round(x[:, 2] * 255).to(torch.int64)
    assert (got_id == torch.from_numpy(s.frame % 251)[:, None, None]).all()
    assert torch.allclose(x[:, 0], torch.tensor(200 / 255)) and torch.allclose(x[:, 1], torch.tensor(7 / 255))


def test_frame_stride_keeps_every_kth_frame(dataset):
    root, _ = dataset
    full = I.image_samples(root / "timeline", root / "frames", ["a", "b"])
    s3 = I.image_samples(root / "timeline", root / "frames", ["a", "b"], frame_stride=3)
    for d in ("a", "b"):
        assert s3.frame[s3.drive == d].tolist() == full.frame[full.drive == d][::3].tolist()
        assert s3.counts[d].kept == len(full.frame[full.drive == d][::3])
    with pytest.raises(ValueError, match="frame_stride"):
        I.image_samples(root / "timeline", root / "frames", ["a"], frame_stride=0)


def test_errors_name_the_path(tmp_path):
    make_drive(tmp_path, "a", np.arange(10))
    tl, fr = tmp_path / "timeline", tmp_path / "frames"
    with pytest.raises(FileNotFoundError, match=str(tl / "drive=zz" / "part.parquet")):
        I.image_samples(tl, fr, ["zz"])
    (tl / "drive=nofr").mkdir()
    pl.read_parquet(tl / "drive=a" / "part.parquet").write_parquet(tl / "drive=nofr" / "part.parquet")
    with pytest.raises(FileNotFoundError, match=str(fr / "drive=nofr")):
        I.image_samples(tl, fr, ["nofr"])
    with pytest.raises(ValueError, match=r"drive=a.*lacks column.*'torque'"):
        I.image_samples(tl, fr, ["a"], targets=("speed_mps", "torque"))
    make_drive(tmp_path, "bad", np.arange(10), extra_frames=[(3, 999)])
    with pytest.raises(ValueError, match=r"drive=bad/part.parquet.*not in the shards.*\[999\]"):
        I.image_samples(tl, fr, ["bad"])


def test_image_stats_match_numpy(dataset):
    root, _ = dataset
    s = I.image_samples(root / "timeline", root / "frames", ["a", "b"])
    rgb = np.stack([frame_img(int(f))[..., ::-1] for f in s.frame]).astype(np.float64) / 255
    mean, std = I.image_stats(s, max_frames=len(s))
    np.testing.assert_allclose(mean, rgb.reshape(-1, 3).mean(0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(std, rgb.reshape(-1, 3).std(0), rtol=0, atol=1e-12)
    assert std[2] > 0 and std[0] < 1e-12  # R is constant 200, B carries the id
    m1, s1 = I.image_stats(s, max_frames=7, seed=3)
    m2, s2 = I.image_stats(s, max_frames=7, seed=3)
    assert (m1 == m2).all() and (s1 == s2).all() and not np.allclose(s1, std, atol=1e-6)


def test_batches_deterministic_and_complete(dataset):
    root, _ = dataset
    s = I.image_samples(root / "timeline", root / "frames", ["a", "b"])
    idx = np.arange(3, len(s))
    norm = I.target_norm(s.Y[idx], s.targets)
    mk = lambda **kw: I.ImageBatches(s, idx, 8, seed=5, target_norm=norm, **kw)  # noqa: E731
    b1, b2 = mk(shuffle=True, augment=I.AugmentConfig()), mk(shuffle=True, augment=I.AugmentConfig())
    e0a, e0b, e1 = list(b1.epoch(0)), list(b2.epoch(0)), list(b1.epoch(1))
    assert len(e0a) == len(b1) == math.ceil(len(idx) / 8)
    for (xa, ya), (xb, yb) in zip(e0a, e0b, strict=True):
        assert torch.equal(xa, xb) and torch.equal(ya, yb)
    assert not np.array_equal(b1.order(0), b1.order(1))
    assert sorted(b1.order(0).tolist()) == idx.tolist() == sorted(b1.order(1).tolist())
    assert sum(len(x) for x, _ in e1) == len(idx)
    # unaugmented: each row's content and normalised target are those of its sample, every sample once
    plain = mk(shuffle=True, augment=None)
    seen = []
    for (x, y), order in zip(plain.epoch(2), np.split(plain.order(2), range(8, len(idx), 8)), strict=True):
        assert (torch.round(x[:, 2, 0, 0] * 255).numpy() == s.frame[order] % 251).all()
        np.testing.assert_allclose(invert_norm(y.numpy(), norm), s.Y[order], atol=1e-5)
        seen += order.tolist()
    assert sorted(seen) == idx.tolist()
    assert mk(shuffle=False, augment=None).order(4).tolist() == idx.tolist()
    ys = torch.cat([y for _, y in mk(shuffle=False, augment=None).epoch(0)]).numpy()
    np.testing.assert_allclose(ys, apply_norm(s.Y[idx], norm, "targets"), atol=1e-6)
    np.testing.assert_allclose(ys.mean(0), 0, atol=1e-5)
    np.testing.assert_allclose(ys.std(0), 1, atol=1e-4)
    with pytest.raises(ValueError, match="target_norm"):
        I.ImageBatches(s, idx, 8, shuffle=False, seed=0, augment=None,
                       target_norm=I.target_norm(s.Y[:, ::-1], s.targets[::-1]))


def rand_batch(n=6, h=H, w=W, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, 3, h, w, generator=g), np.random.default_rng(seed).normal(size=(n, 2)).astype(
        np.float32)


def test_hflip_mirrors_and_negates_steer_only():
    x, y = rand_batch()
    cfg = I.AugmentConfig(brightness=0, rotation_deg=0, shear=0, hflip=True, flip_prob=1.0)
    x0, y0 = x.clone(), y.copy()
    xa, ya = I.augment_batch(x, y, np.random.default_rng(0), cfg, steer_index=1)
    assert torch.equal(xa, torch.flip(x, dims=[3]))
    np.testing.assert_array_equal(ya[:, 1], -y[:, 1])
    np.testing.assert_array_equal(ya[:, 0], y[:, 0])
    assert torch.equal(x, x0) and np.array_equal(y, y0)  # pure
    half = I.AugmentConfig(brightness=0, rotation_deg=0, shear=0)
    xh, yh = I.augment_batch(x, y, np.random.default_rng(2), half, steer_index=1)
    flipped = yh[:, 1] != y[:, 1]
    for k in range(len(x)):
        assert torch.equal(xh[k], torch.flip(x[k], dims=[2]) if flipped[k] else x[k])


def test_brightness_bounds_and_all_off_is_raw():
    x, y = rand_batch(n=64)
    cfg = I.AugmentConfig(brightness=0.2, rotation_deg=0, shear=0, hflip=False)
    xb, yb = I.augment_batch(x, y, np.random.default_rng(0), cfg, 1)
    assert xb.min() >= 0 and xb.max() <= 1 and np.array_equal(yb, y)
    half = torch.full((64, 3, H, W), 0.5)
    f = I.augment_batch(half, y, np.random.default_rng(0), cfg, 1)[0] / 0.5
    assert (f == f[:, :1, :1, :1]).all()  # one factor per image
    f = f[:, 0, 0, 0]
    assert (f >= 0.8 - 1e-6).all() and (f <= 1.2 + 1e-6).all() and f.min() < 0.85 and f.max() > 1.15
    bright = torch.full((64, 3, H, W), 0.95)
    xc = I.augment_batch(bright, y, np.random.default_rng(0), cfg, 1)[0]
    assert xc.max() == 1.0 and torch.allclose(xc[f * 0.95 > 1], torch.tensor(1.0))  # clipped
    off = I.AugmentConfig(brightness=0, rotation_deg=0, shear=0, hflip=False)
    xo, yo = I.augment_batch(x, y, np.random.default_rng(0), off, 1)
    assert torch.equal(xo, x) and np.array_equal(yo, y)


def test_affine_warp_identity_direction_and_aspect():
    x, _ = rand_batch(n=4, h=9, w=15)
    assert torch.equal(I.affine_warp(x, np.zeros(4), np.zeros(4)), x)  # zero: an exact copy
    tiny = I.affine_warp(x, np.full(4, 1e-12), np.zeros(4))  # the warp path, float32 grid rounding only
    assert (tiny - x).abs().max() < 5e-6
    part = I.affine_warp(x, np.array([0.0, 0.3, 0.0, 0.0]), np.array([0.0, 0.0, 0.1, 0.0]))
    assert torch.equal(part[[0, 3]], x[[0, 3]]) and not torch.equal(part[1], x[1])
    dot = torch.zeros(1, 3, 9, 15)
    dot[0, :, 4, 7 + 3] = 1.0  # 3 px right of the centre (7, 4)
    rot = I.affine_warp(dot, np.array([math.pi / 2]), np.zeros(1))[0, 0]
    assert divmod(int(rot.argmax()), 15) == (4 - 3, 7) and rot.max() > 0.999  # counter-clockwise: up
    dot2 = torch.zeros(1, 3, 9, 15)
    dot2[0, :, 4 + 2, 7] = 1.0  # 2 px below the centre
    sh = I.affine_warp(dot2, np.zeros(1), np.array([math.atan(0.5)]))[0, 0]
    assert divmod(int(sh.argmax()), 15) == (6, 8) and sh.max() > 0.999  # x' = x + 0.5 * y


def test_rotation_and_shear_are_drawn_and_bounded():
    x, y = rand_batch(n=32, h=16, w=16)
    cfg = I.AugmentConfig(brightness=0, rotation_deg=20, shear=0.15, hflip=False)
    xa, ya = I.augment_batch(x, y, np.random.default_rng(0), cfg, 1)
    assert np.array_equal(ya, y) and xa.shape == x.shape
    assert ((xa - x).abs().flatten(1).max(1).values > 0.05).all()  # every image warped
    zero = I.AugmentConfig(brightness=0, rotation_deg=0.0, shear=0.0, hflip=False)
    assert torch.equal(I.augment_batch(x, y, np.random.default_rng(0), zero, 1)[0], x)
    with pytest.raises(ValueError):
        I.AugmentConfig(brightness=1.5)


def test_time_block_split_analytic():
    t = np.concatenate([T0 + np.arange(1000) * 100 * MS, T0 + 5 + np.arange(300) * 100 * MS])  # 100 s, 30 s
    drive = np.array(["x"] * 1000 + ["y"] * 300)
    tr, va = I.time_block_split(t, drive, block_s=10.0, val_every=3, gap_s=1.0)
    assert tr.dtype == np.int64 and (np.diff(tr) > 0).all() and (np.diff(va) > 0).all()
    s_rel = (t - np.where(drive == "x", T0, T0 + 5)) / 1e9
    block = np.floor(s_rel / 10 + 1e-9).astype(int)
    np.testing.assert_array_equal(va, np.flatnonzero(block % 3 == 2))  # blocks 2, 5, 8 of x; 2 of y
    # a training sample is >= 1 s from every validation sample of its drive; the rest are dropped
    for d in ("x", "y"):
        vt = t[va][drive[va] == d]
        tt = t[tr][drive[tr] == d]
        assert np.abs(tt[:, None] - vt[None, :]).min() >= 1e9
    dropped = np.setdiff1d(np.arange(len(t)), np.union1d(tr, va))
    assert len(np.intersect1d(tr, va)) == 0 and len(tr) + len(va) + len(dropped) == len(t)
    near = np.array([np.abs(t[i] - t[va][drive[va] == drive[i]]).min() < 1e9 for i in dropped])
    # 0.1 s samples, gap 1 s (strict): 9 dropped on each side of x's 3 blocks, 9 before y's block 2 (its end)
    assert near.all() and len(dropped) == 3 * 18 + 9
    assert set(drive[va]) == {"x", "y"}


def test_time_block_split_short_drive_fallback_and_windows():
    t = T0 + np.arange(150) * 100 * MS  # 15 s: blocks 0, 1 only with block_s=10, val_every=3
    drive = np.zeros(150, int)
    tr, va = I.time_block_split(t, drive, block_s=10.0, val_every=3, gap_s=0.5)
    np.testing.assert_array_equal(va, np.arange(100, 150))  # the last block
    np.testing.assert_array_equal(tr, np.arange(0, 96))  # 9.6 s .. 9.9 s are closer than 0.5 s to 10.0 s
    with pytest.raises(ValueError):
        I.time_block_split(t, drive, block_s=10.0, val_every=1, gap_s=0.5)
    # windows of 2 s every 1 s: gap = one window length, so no training window overlaps a validation one
    t0 = T0 + np.arange(100) * 1000 * MS
    tr, va = I.time_block_split(t0, np.zeros(100, int), block_s=10.0, val_every=2, gap_s=2.0)
    lo, hi = t0[tr], t0[tr] + 2000 * MS
    assert not ((lo[:, None] < t0[va][None, :] + 2000 * MS) & (t0[va][None, :] < hi[:, None])).any()
