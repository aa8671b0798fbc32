"""The streaming N2C controller: step-by-step outputs equal batch prediction (run_sequence) over the same
inputs, reset() starts over, outputs are clipped to the target ranges, and inputs are standardised."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.control import TARGET_RANGES, N2CController, run_sequence
from pipeline.models import CONTROLLER_NETS, LoadedModel, build, load, save

SMALL = {
    "lstm5": {"units": [16, 12, 8, 6, 4]},
    "conv_lstm": {"conv_channels": [8, 8], "units": [12, 8, 6, 4]},
    "conv": {"channels": [8, 8, 8, 8, 8]},
}
NORM = {"inputs": {"speed_mps": {"mean": 8.0, "std": 4.0}, "steer_rad": {"mean": 0.05, "std": 0.5}},
        "targets": {"throttle": {"mean": 0.2, "std": 0.1}, "brake": {"mean": 0.1, "std": 0.1},
                    "torque": {"mean": 0.0, "std": 0.3}}}
META = {"norm": NORM, "inputs": ["speed_mps", "steer_rad"], "targets": ["throttle", "brake", "torque"]}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _saved(tmp_path, name: str, meta: dict = META) -> LoadedModel:
    torch.manual_seed(0)
    config = {"n_in": 2, "n_out": 3, **SMALL[name]}
    module = build(name, **config)
    with torch.no_grad():  # larger head weights, so that outputs reach the clip bounds
        module.head.linear.weight.mul_(50.0)
    return load(save(tmp_path / f"{name}.pt", module, name=name, config=config, meta=meta))


def _drive(n: int = 300, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0.0, 20.0, n), rng.normal(0.0, 0.6, n)], axis=1)  # m/s, rad


@pytest.mark.parametrize("name", CONTROLLER_NETS)
def test_steps_equal_run_sequence_and_reset_starts_over(tmp_path, name):
    model = _saved(tmp_path, name)
    X = _drive()
    Y = run_sequence(model, X)
    assert Y.shape == (300, 3) and Y.dtype == np.float32
    assert np.ptp(Y, axis=0).max() > 0.1  # the outputs do follow the inputs
    ctrl = N2CController(model.path)
    steps = np.array([ctrl.step(float(v), float(s)) for v, s in X])
    np.testing.assert_allclose(steps, Y, atol=1e-5, rtol=0)
    ctrl.reset()
    np.testing.assert_allclose(ctrl.step(*X[0]), Y[0], atol=1e-5, rtol=0)
    assert ctrl.step(*X[1]) != ctrl.step(*X[1])  # the state is carried: same input, new output
    ctrl.reset()
    np.testing.assert_allclose(ctrl.step(speed_mps=X[0, 0], steer_rad=X[0, 1]), Y[0], atol=1e-5, rtol=0)


def test_run_sequence_clips_to_the_target_ranges_and_batches(tmp_path):
    model = _saved(tmp_path, "lstm5")
    X = np.stack([_drive(40, seed) for seed in range(5)])
    Y = run_sequence(model, X, batch_size=2)
    for j, name in enumerate(META["targets"]):
        lo, hi = TARGET_RANGES[name]
        assert Y[..., j].min() >= lo and Y[..., j].max() <= hi
    assert (Y[..., 0] == 0.0).any()  # the raw tanh goes below 0 and is clipped to the throttle range
    np.testing.assert_array_equal(run_sequence(model, X[3]), Y[3])
    with torch.no_grad():  # unclipped raw net output on the standardised inputs
        x = (X - [8.0, 0.05]) / [4.0, 0.5]
        raw = model.module(torch.from_numpy(x.astype(np.float32)))[0].numpy()
    assert raw[..., 0].min() < 0
    np.testing.assert_allclose(Y, np.clip(raw, [0, 0, -1], [1, 1, 1]), atol=1e-6)


def test_inputs_follow_meta_order_and_unknown_targets_are_not_clipped(tmp_path):
    # norm.json lists speed first; this model takes steer first: each input gets its own statistics
    meta = {**META, "inputs": ["steer_rad", "speed_mps"], "targets": ["throttle", "brake", "other"]}
    model = _saved(tmp_path, "conv", meta)
    X = _drive(30)[:, ::-1]
    Y = run_sequence(model, X)
    with torch.no_grad():
        x = (X - [0.05, 8.0]) / [0.5, 4.0]
        raw = model.module(torch.from_numpy(x[None].astype(np.float32)))[0][0].numpy()
    assert raw[:, 2].min() < 0
    np.testing.assert_allclose(Y, np.clip(raw, [0, 0, -np.inf], [1, 1, np.inf]), atol=1e-6)
    out = N2CController(model).step(steer_rad=X[0, 0], speed_mps=X[0, 1])
    np.testing.assert_allclose(out, Y[0], atol=1e-5)


def test_controller_refuses_bad_use(tmp_path):
    model = _saved(tmp_path, "conv")
    ctrl = N2CController(model)
    with pytest.raises(TypeError):
        ctrl.step(1.0)
    with pytest.raises(TypeError):
        ctrl.step(speed_mps=1.0)
    with pytest.raises(ValueError, match="sequence"):
        N2CController(LoadedModel(build("pilotnet"), "pilotnet", {}, META))
    with pytest.raises(ValueError, match="no statistics"):
        run_sequence(LoadedModel(model.module, "conv", {}, {**META, "inputs": ["a", "b"]}), _drive(5))
