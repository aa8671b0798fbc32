"""The streaming N2C controller: step-by-step outputs equal batch prediction (run_sequence) over the same
inputs, reset() starts over, outputs are clipped to the target ranges, and inputs are standardised; the
same for nets that derive causal differences (acceleration, steering rate) inside them."""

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
FEATURES = {"lags": [2, 5], "scale": [0.3, 0.2, 0.15, 0.1]}  # causal differences inside the net
NETS = [*CONTROLLER_NETS, *(f"{n}+features" for n in CONTROLLER_NETS)]
META = {"norm": NORM, "inputs": ["speed_mps", "steer_rad"], "targets": ["throttle", "brake", "torque"]}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _saved(tmp_path, name: str, meta: dict = META) -> LoadedModel:
    torch.manual_seed(0)
    name, _, featured = name.partition("+")
    config = {"n_in": 2, "n_out": 3, **SMALL[name], **({"features": FEATURES} if featured else {})}
    module = build(name, **config)
    with torch.no_grad():  # larger head weights, so that outputs reach the clip bounds
        module.head.linear.weight.mul_(50.0)
    return load(save(tmp_path / f"{name}.pt", module, name=name, config=config, meta=meta))


def _drive(n: int = 300, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0.0, 20.0, n), rng.normal(0.0, 0.6, n)], axis=1)  # m/s, rad


@pytest.mark.parametrize("name", NETS)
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


def _reference_bounded(model: LoadedModel, X: np.ndarray, context: int) -> np.ndarray:
    """The bounded-context rule by brute force: the output at t is the last of one whole run from the zero
    state over X[s:t+1], s = max(t // h - 1, 0) * h, h = context // 2."""
    h = context // 2
    return np.stack([run_sequence(model, X[max(t // h - 1, 0) * h:t + 1], context=None)[-1]
                     for t in range(len(X))])


def _context(name: str) -> int:
    """A context whose half covers the net's receptive field (a conv's 11 steps, 16 with a lag of 5), the
    condition under which a conv's one whole run is the staggered rule."""
    return 40 if name.endswith("+features") else 20


@pytest.mark.parametrize("name", NETS)
def test_bounded_context_is_the_staggered_rule_in_batch_and_streaming(tmp_path, name):
    ctx = _context(name)
    model = _saved(tmp_path, name, {**META, "context_steps": ctx})
    X = _drive(130)
    want = _reference_bounded(model, X, ctx)
    Y = run_sequence(model, X)  # the model's own context by default
    np.testing.assert_allclose(Y, want, atol=1e-5, rtol=0)
    np.testing.assert_allclose(run_sequence(model, np.stack([X, X[::-1]]))[1],
                               _reference_bounded(model, X[::-1], ctx), atol=1e-5, rtol=0)
    ctrl = N2CController(model)
    np.testing.assert_allclose(np.array([ctrl.step(*x) for x in X]), want, atol=1e-5, rtol=0)
    ctrl.reset()
    np.testing.assert_allclose(ctrl.step(*X[0]), want[0], atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", NETS)
def test_bounded_context_forgets_what_came_before_it(tmp_path, name):
    """An output depends on at most `context` inputs: rewriting everything earlier leaves it alone (with
    one state over the whole drive, a recurrent net's outputs move)."""
    ctx = _context(name)
    model = _saved(tmp_path, name, {**META, "context_steps": ctx})
    X = _drive(200)
    X2 = X.copy()
    X2[:100] = _drive(100, seed=9)
    Y, Y2 = run_sequence(model, X), run_sequence(model, X2)
    np.testing.assert_allclose(Y2[100 + ctx:], Y[100 + ctx:], atol=1e-6, rtol=0)  # beyond reach
    assert np.abs(Y2[100:110] - Y[100:110]).max() > 1e-3  # within reach, the rewrite is seen
    whole, whole2 = run_sequence(model, X, context=None), run_sequence(model, X2, context=None)
    if name.partition("+")[0] == "conv":  # a receptive field within half the context: bounded anyway
        np.testing.assert_allclose(whole, Y, atol=1e-5, rtol=0)
    else:
        assert np.abs(whole2[150:] - whole[150:]).max() > 1e-6


def test_a_model_file_without_context_runs_one_state_and_bad_contexts_are_refused(tmp_path):
    model = _saved(tmp_path, "lstm5")
    X = _drive(100)
    np.testing.assert_array_equal(run_sequence(model, X), run_sequence(model, X, context=None))
    for bad in (1, 2.5, "window", True):
        with pytest.raises(ValueError, match="context must be an int >= 2"):
            run_sequence(model, X, context=bad)
