"""Controller batches: standardisation with the training statistics, the augmentations (mirror negates
exactly steering angle and torque, time warping keeps the ends and the values' range, noise), and
epochs that are a pure function of (seed, epoch)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.dataset.sequence_batches import SequenceAugment, SequenceBatches, mirror, time_warp

INPUTS, TARGETS = ["speed_mps", "steer_rad"], ["throttle", "brake", "torque"]
NORM = {"inputs": {"speed_mps": {"mean": 10.0, "std": 2.0}, "steer_rad": {"mean": 0.1, "std": 0.5}},
        "targets": {t: {"mean": 0.0, "std": 1.0} for t in TARGETS}}


def _data(n=40, T=50, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(n, T, 2)).astype(np.float32) + [10.0, 0.1],
            rng.uniform(-1, 1, size=(n, T, 3)).astype(np.float32))


def test_standardised_inputs_raw_targets_and_each_window_once():
    X, Y = _data()
    b = SequenceBatches(X, Y, NORM, np.arange(40), inputs=INPUTS, targets=TARGETS, batch_size=16,
                        shuffle=False)
    xs, ys = zip(*b.epoch(0), strict=True)
    x, y = np.concatenate([t.numpy() for t in xs]), np.concatenate([t.numpy() for t in ys])
    np.testing.assert_allclose(x, (X - [10.0, 0.1]) / [2.0, 0.5], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(y, Y)
    assert [len(t) for t in xs] == [16, 16, 8]


def test_epochs_are_a_function_of_seed_and_epoch():
    X, Y = _data()
    aug = SequenceAugment()
    mk = lambda seed: SequenceBatches(X, Y, NORM, np.arange(40), inputs=INPUTS, targets=TARGETS,  # noqa: E731
                                      batch_size=8, seed=seed, augment=aug)
    e = lambda b, k: np.concatenate([x.numpy() for x, _ in b.epoch(k)])  # noqa: E731
    np.testing.assert_array_equal(e(mk(1), 3), e(mk(1), 3))
    assert not np.array_equal(e(mk(1), 3), e(mk(1), 4))
    assert not np.array_equal(e(mk(1), 3), e(mk(2), 3))


def test_mirror_negates_exactly_steering_and_torque():
    X, Y = _data(n=4)
    x, y = X.copy(), Y.copy()
    mask = np.array([True, False, True, False])
    mirror(x, y, mask, INPUTS, TARGETS)
    np.testing.assert_array_equal(x[mask, :, 1], -X[mask, :, 1])
    np.testing.assert_array_equal(y[mask, :, 2], -Y[mask, :, 2])
    np.testing.assert_array_equal(x[mask, :, 0], X[mask, :, 0])  # speed unchanged
    np.testing.assert_array_equal(y[mask, :, :2], Y[mask, :, :2])  # throttle, brake unchanged
    np.testing.assert_array_equal(x[~mask], X[~mask])


def test_time_warp_identity_ends_and_analytic_resampling():
    T = 50
    ramp = np.tile(np.arange(T, dtype=np.float32)[None, :, None], (3, 1, 1))
    a = np.array([0.0, 0.5, -0.5])
    (w,) = time_warp([ramp], a)
    np.testing.assert_array_equal(w[0], ramp[0])  # strength 0 is the identity
    k = np.arange(T)
    tau = k + a[1] * (T - 1) / np.pi * np.sin(np.pi * k / (T - 1))
    np.testing.assert_allclose(w[1, :, 0], tau, atol=1e-4)  # a ramp resampled at tau is tau
    assert w[1, 0, 0] == 0 and w[1, -1, 0] == T - 1  # the ends stay put
    assert np.all(np.diff(w[2, :, 0]) > 0)  # monotone
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(w[1], ramp[1])


def test_noise_is_on_standardised_inputs_only():
    X, Y = _data()
    b = SequenceBatches(X, Y, NORM, np.arange(40), inputs=INPUTS, targets=TARGETS, batch_size=40,
                        shuffle=False, augment=SequenceAugment(mirror=0, time_warp=0, noise_std=0.1))
    x, y = next(b.epoch(0))
    clean = (X - [10.0, 0.1]) / [2.0, 0.5]
    resid = x.numpy() - clean
    assert resid.std() == pytest.approx(0.1, rel=0.05)
    np.testing.assert_array_equal(y.numpy(), Y)


def test_augment_from_params():
    assert SequenceAugment.from_params(None) is None
    assert SequenceAugment.from_params({"enabled": False, "mirror": 0.5}) is None
    assert SequenceAugment.from_params({"mirror": 0.0, "time_warp": 0.1, "noise_std": 0}).time_warp == 0.1
