"""The image nets' training (train_jobs.train_image) end to end on a tiny synthetic camera whose targets
are a function of the frame: speed is the background brightness, the steering angle the horizontal
position of a red bar (mirroring the frame negates it, as the hflip augmentation assumes).

The frames are independent draws, so a held-out drive is the same distribution: a net that has learnt
anything beats the mean predictor there, in eval mode, through the model file and predict_image."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
import torch

from pipeline import models
from pipeline.evaluate.metrics import error_metrics
from pipeline.evaluate.predict import predict_image
from pipeline.learn import loop as train
from pipeline.learn.jobs import precise_bn_config, recompute_batch_norm, train_image
from pipeline.video.frame_store import open_frame_shards, write_frame_shards

H, W, BAR = 16, 32, 4
T0 = 1_700_000_000_000_000_000
FRAME_NS = 50_000_000  # 20 frames/s, one timeline row per frame
TARGETS = ["speed_mps", "steer_rad"]


def frame(bright: float, col: int) -> np.ndarray:
    """A BGR frame: grey background of `bright`, a red bar BAR columns wide from column `col`."""
    img = np.full((H, W, 3), round(255 * bright), np.uint8)
    img[:, col:col + BAR] = (0, 0, 255)
    return img


def write_drive(root, name: str, imgs: np.ndarray, speed: np.ndarray, steer: np.ndarray) -> None:
    """A drive of BGR frames `imgs` [n, H, W, 3], one timeline row per frame with these targets."""
    n = len(imgs)
    ids = np.arange(n, dtype=np.int64)
    t = T0 + FRAME_NS * ids
    tl = pl.DataFrame({"t_ns": t, "segment": np.zeros(n, np.int32), "speed_mps": speed, "steer_rad": steer,
                       "frame": ids})
    (root / "timeline" / f"drive={name}").mkdir(parents=True)
    tl.write_parquet(root / "timeline" / f"drive={name}" / "part.parquet")
    write_frame_shards(((int(i), imgs[i]) for i in ids), root / "frames" / f"drive={name}", shard_frames=128,
                       frame_times=pl.DataFrame({"frame": ids, "t_ns": t}))


def make_drive(root, name: str, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    bright = rng.uniform(0.15, 0.85, n)
    col = rng.integers(0, W - BAR + 1, n)
    speed = 20.0 * bright  # m/s
    steer = 0.04 * ((col + BAR / 2) - W / 2)  # rad, odd under a left-right mirror
    write_drive(root, name, np.stack([frame(bright[i], int(col[i])) for i in range(n)]), speed, steer)


@pytest.fixture(scope="module")
def camera(tmp_path_factory):
    root = tmp_path_factory.mktemp("camera")
    make_drive(root, "train_a", 240, seed=1)
    make_drive(root, "train_b", 180, seed=2)
    make_drive(root, "test", 200, seed=3)
    return root


def _params(**vision) -> dict:
    v = {"nets": ["vision", "pilotnet"], "targets": TARGETS, "epochs": 4, "patience": None, "batch_size": 12,
         "lr": 0.003, "decay": 1e-4, "adam_eps": 1e-7, "frame_stride": 1,
         "validation": {"block_s": 2.0, "val_every": 5, "gap_s": 0.1},
         "augment": {"brightness": 0.0, "rotation_deg": 10.0, "shear": 0.1, "hflip": True},
         "net": {"vision": {"input_hw": [H, W], "base_filters": 8, "blocks_per_module": 1},
                 "pilotnet": {"input_hw": [66, 200]}}}
    v.update(vision)
    return {"seed": 0, "threads": 1, "device": "cpu", "vision": v}


def _train(root, out, net="vision", **vision):
    return train_image(root / "timeline", root / "frames", out, dataset="syn", net=net,
                       train_drives=["train_a", "train_b"], params=_params(**vision), live_dir=None,
                       checkpoint=str(out) + ".ckpt")


def _test_rmse(root, model_path) -> tuple[np.ndarray, np.ndarray, pl.DataFrame]:
    """(net's RMSE, the training mean's RMSE) per target on the held-out drive, and the predictions."""
    model = models.load(model_path)
    assert not model.module.training  # the model file loads in eval mode: running statistics
    tl = pl.read_parquet(root / "timeline" / "drive=test" / "part.parquet")
    pred = predict_image(model, tl, open_frame_shards(root / "frames" / "drive=test"))
    m = error_metrics(pred, TARGETS)
    mean = np.array([model.meta["norm"]["targets"][t]["mean"] for t in TARGETS])
    y = pred.select(TARGETS).to_numpy()
    return np.array([m[t]["rmse"] for t in TARGETS]), np.sqrt(((y - mean) ** 2).mean(axis=0)), pred


@pytest.fixture(scope="module")
def vision_model(camera, tmp_path_factory):
    out = tmp_path_factory.mktemp("vision") / "vision.pt"
    torch.set_num_threads(1)
    result = _train(camera, out)
    return out, result


def test_vision_beats_the_mean_in_eval_mode(camera, vision_model):
    """The net as saved (eval mode, batch-norm running statistics) beats the mean predictor clearly on
    both targets of a held-out drive. Running statistics left by training on augmented batches of 12
    (momentum 0.1, a short last batch) do worse: at this scale RMSE / mean's RMSE was 0.29 (speed) and
    0.49 (steer), a validation loss going 0.27, 0.27, 0.45, 0.33; with precise batch norm 0.16 and 0.31,
    0.38, 0.18, 0.17, 0.14."""
    path, result = vision_model
    rmse, mean_rmse, pred = _test_rmse(camera, path)
    assert pred.height == 200 and pred["frame"].to_list() == list(range(200))
    assert np.isfinite(pred.select(["speed_mps_pred", "steer_rad_pred"]).to_numpy()).all()
    assert (rmse < 0.5 * mean_rmse).all(), (rmse, mean_rmse)
    assert (rmse / mean_rmse).mean() < 0.3, (rmse, mean_rmse)
    assert result.best_val_loss < 0.25, result.history  # normalised MSE summed over 2 targets (mean: ~2)


def test_model_file_predicts_what_the_module_does(camera, vision_model):
    path, _ = vision_model
    model = models.load(path)
    assert model.meta["kind"] == "image" and model.meta["targets"] == TARGETS
    tl = pl.read_parquet(camera / "timeline" / "drive=test" / "part.parquet")
    shards = open_frame_shards(camera / "frames" / "drive=test")
    pred = predict_image(model, tl, shards, batch=7)  # batch size must not matter in eval mode
    from pipeline.dataset.image_data import frames_input
    from pipeline.dataset.norm import invert_norm

    with torch.no_grad():
        direct = invert_norm(model.module(frames_input(shards, np.arange(200))).numpy(), model.meta["norm"],
                             "targets")
    np.testing.assert_allclose(pred["speed_mps_pred"].to_numpy(), direct[:, 0], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(pred["steer_rad_pred"].to_numpy(), direct[:, 1], rtol=1e-5, atol=1e-5)


def _weights(path) -> dict[str, torch.Tensor]:
    return models.load(path).module.state_dict()


def _assert_same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_same_seed_same_weights_and_resume(camera, vision_model, tmp_path, monkeypatch):
    """Same seed -> bit-identical weights (running statistics included); a run killed after its first
    epoch's checkpoint resumes to the same weights too."""
    path, _ = vision_model
    want = _weights(path)
    _train(camera, tmp_path / "again.pt")
    _assert_same(want, _weights(tmp_path / "again.pt"))

    save = train._save_checkpoint

    def save_then_die(p, state):
        save(p, state)
        if state["epoch"] == 1:
            raise KeyboardInterrupt("killed after epoch 2")

    monkeypatch.setattr(train, "_save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        _train(camera, tmp_path / "resumed.pt")
    monkeypatch.setattr(train, "_save_checkpoint", save)
    assert (tmp_path / "resumed.pt.ckpt").is_file()
    result = _train(camera, tmp_path / "resumed.pt")
    assert result.resumed_from == 2
    _assert_same(want, _weights(tmp_path / "resumed.pt"))


def test_precise_bn_can_be_switched_off(camera, tmp_path):
    """precise_bn: false keeps training's running statistics (and gives other weights than the default)."""
    r = _train(camera, tmp_path / "off.pt", epochs=1, precise_bn=False)
    on = _train(camera, tmp_path / "on.pt", epochs=1)
    assert r.epochs_run == on.epochs_run == 1
    a, b = _weights(tmp_path / "off.pt"), _weights(tmp_path / "on.pt")
    conv = "backbone.0.weight"
    assert torch.equal(a[conv], b[conv])  # the same training ...
    assert not torch.equal(a["backbone.1.running_var"], b["backbone.1.running_var"])  # ... other statistics


def test_pilotnet_trains_without_batch_norm(camera, tmp_path):
    r = _train(camera, tmp_path / "pilotnet.pt", net="pilotnet", epochs=1)
    assert r.epochs_run == 1 and np.isfinite(r.best_val_loss)
    rmse, mean_rmse, _ = _test_rmse(camera, tmp_path / "pilotnet.pt")
    assert np.isfinite(rmse).all() and np.isfinite(mean_rmse).all()


def test_recompute_batch_norm_gives_the_population_statistics():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4), torch.nn.Dropout(0.5),
                              torch.nn.Linear(4, 2), torch.nn.BatchNorm1d(2))
    x = torch.randn(96, 3) * 3 + 1
    net.train()
    for _ in range(5):  # running statistics of other inputs
        net(torch.randn(8, 3))
    n = recompute_batch_norm(net, [(x[i:i + 32], None) for i in range(0, 96, 32)])
    assert n == 96 and net.training and net[1].momentum == 0.1
    with torch.no_grad():
        h = net[0](x)
        torch.testing.assert_close(net[1].running_mean, h.mean(0))
        # PyTorch keeps the unbiased variance of each batch; the average of three is close to the whole's
        torch.testing.assert_close(net[1].running_var, h.var(0), rtol=0.1, atol=1e-3)
        # each batch leaves net[1] (in train mode) with mean = its bias, so net[4] saw the mean
        # net[3](bias) exactly, as long as dropout was off (on, it would scale and zero features)
        torch.testing.assert_close(net[4].running_mean, net[3](net[1].bias[None])[0], rtol=1e-5, atol=1e-6)
    # a net without batch norm, or no batches: nothing changes
    assert recompute_batch_norm(torch.nn.Linear(2, 2), [(torch.zeros(4, 2), None)]) == 0
    before = net[1].running_var.clone()
    assert recompute_batch_norm(net, []) == 0
    assert torch.equal(net[1].running_var, before)


def test_precise_bn_config():
    assert precise_bn_config(None) == {"enabled": True, "max_frames": 2048, "batch_size": 64}
    assert precise_bn_config(False)["enabled"] is False
    assert precise_bn_config({"max_frames": 100}) == {"enabled": True, "max_frames": 100, "batch_size": 64}
    with pytest.raises(ValueError, match="unknown key"):
        precise_bn_config({"frames": 3})
    with pytest.raises(ValueError, match=">= 2"):
        precise_bn_config({"batch_size": 1})
