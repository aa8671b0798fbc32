"""The nets of pipeline.models: registry, parameter counts, Keras-style init, causality and streaming
state of the sequence nets, image-net shapes, and the model file format (round trip and bad files)."""

from __future__ import annotations

import shutil

import pytest
import torch

from pipeline.models import (
    BASELINES,
    CONTROLLER_NETS,
    IMAGE_NETS,
    build,
    count_parameters,
    load,
    save,
)
from pipeline.models.init import keras_lstm_init_

# small-but-real versions of the controller nets (every layer type and count kept, fewer units)
SMALL = {
    "lstm5": {"units": [12, 10, 8, 6, 4]},
    "conv_lstm": {"conv_channels": [8, 8], "units": [10, 8, 6, 4]},
    "conv": {"channels": [8, 8, 8, 8, 8]},
}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _small(name: str, seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return build(name, n_in=2, n_out=3, **SMALL[name]).eval()


def test_lstm5_parameter_count_matches_the_paper_layout():
    # Keras counts 1,090,943: one bias per gate; PyTorch keeps bias_ih and bias_hh (+2,880)
    assert count_parameters(build("lstm5", n_in=2, n_out=3)) == 1_093_823


def test_registry_builds_every_name_with_defaults():
    for name in (*CONTROLLER_NETS, *IMAGE_NETS, *BASELINES):
        m = build(name)
        assert m.kind in ("sequence", "image")
        assert isinstance(m.n_in, int) and isinstance(m.n_out, int)
    assert build("zero", n_out=3, kind="sequence").n_out == 3
    assert build("mean", value=[0.1, 0.0, 0.02], kind="image").kind == "image"
    assert count_parameters(build("mean", value=[0.1, 0.0, 0.02])) == 0


def test_unknown_name_and_parameter_fail_with_the_known_ones():
    with pytest.raises(ValueError, match="known nets: lstm5, conv_lstm, conv, vision, pilotnet, zero, mean"):
        build("lstm6")
    with pytest.raises(ValueError, match="units"):
        build("lstm5", unitz=[3])


def test_lstm_init_is_keras_default():
    torch.manual_seed(0)
    lstm = keras_lstm_init_(torch.nn.LSTM(7, 5, batch_first=True))
    h = 5
    w_ih, w_hh = lstm.weight_ih_l0, lstm.weight_hh_l0
    bound = (6.0 / (7 + 4 * h)) ** 0.5
    assert w_ih.abs().max() <= bound and w_ih.abs().max() > 0.7 * bound
    torch.testing.assert_close(w_hh.T @ w_hh, torch.eye(h), atol=1e-5, rtol=0)
    expected = torch.zeros(4 * h)
    expected[h:2 * h] = 1.0
    torch.testing.assert_close(lstm.bias_ih_l0 + lstm.bias_hh_l0, expected)
    assert torch.all(lstm.bias_hh_l0 == 0)


def test_every_net_is_initialised_keras_style():
    torch.manual_seed(0)
    m = build("lstm5", units=[16, 8])
    for lstm in m.lstm.lstms:
        h = lstm.hidden_size
        torch.testing.assert_close(lstm.weight_hh_l0.T @ lstm.weight_hh_l0, torch.eye(h), atol=1e-5, rtol=0)
        assert torch.all(lstm.bias_ih_l0[h:2 * h] == 1) and torch.all(lstm.bias_hh_l0 == 0)
    lin = m.head.linear
    assert torch.all(lin.bias == 0) and lin.weight.abs().max() <= (6.0 / (8 + 3)) ** 0.5
    conv = build("conv", channels=[4, 4, 4, 4, 6]).convs.convs[4].conv  # weight [6, 4, 3]
    assert torch.all(conv.bias == 0) and conv.weight.abs().max() <= (6.0 / (4 * 3 + 6 * 3)) ** 0.5
    # PyTorch's default (kaiming-uniform, bound 1/sqrt(fan_in)) would reach past this one
    assert conv.weight.abs().max() > 0.8 * (6.0 / (4 * 3 + 6 * 3)) ** 0.5
    for m2 in build("pilotnet").modules():
        if isinstance(m2, torch.nn.Conv2d | torch.nn.Linear):
            assert torch.all(m2.bias == 0)


@pytest.mark.parametrize("name", CONTROLLER_NETS)
def test_sequence_nets_are_causal(name):
    m = _small(name)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(3, 20, 2, generator=g)
    with torch.no_grad():
        y, _ = m(x)
        assert y.shape == (3, 20, 3)
        for t in (0, 5, 12, 18):
            x2 = x.clone()
            x2[:, t + 1:] = torch.randn(x2[:, t + 1:].shape, generator=g) * 5
            y2, _ = m(x2)
            torch.testing.assert_close(y2[:, :t + 1], y[:, :t + 1], atol=1e-6, rtol=0)
            x3 = x.clone()
            x3[:, t] += 3.0
            y3, _ = m(x3)
            # the input at t reaches the output at t (a net ignoring it would give exactly the same)
            change = (y3[:, t] - y[:, t]).abs().max()
            assert change > 1e-8 and change > 0.01 * y[:, t].abs().max()
            torch.testing.assert_close(y3[:, :t], y[:, :t], atol=1e-6, rtol=0)


@pytest.mark.parametrize("name", CONTROLLER_NETS)
def test_chunked_run_with_carried_state_equals_whole_run(name):
    m = _small(name)
    x = torch.randn(2, 23, 2, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        y, _ = m(x)
        parts, state = [], None
        for a, b in ((0, 1), (1, 4), (4, 11), (11, 12), (12, 23)):  # both the step and the bulk paths
            yk, state = m(x[:, a:b], state)
            parts.append(yk)
            assert isinstance(state, tuple) and all(isinstance(s, torch.Tensor) for s in state)
    torch.testing.assert_close(torch.cat(parts, dim=1), y, atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", CONTROLLER_NETS)
def test_sequence_outputs_are_in_tanh_range(name):
    m = _small(name)
    with torch.no_grad():
        y, _ = m(torch.randn(2, 10, 2) * 100)
    assert y.abs().max() <= 1.0


def test_baselines_predict_their_value(tmp_path):
    cfg = {"value": [0.1, 0.0, 0.02], "kind": "sequence", "n_out": 3}
    m = load(save(tmp_path / "mean.pt", build("mean", **cfg), name="mean", config=cfg, meta={})).module
    y, state = m(torch.randn(4, 7, 2))
    assert y.shape == (4, 7, 3) and state == ()
    torch.testing.assert_close(y[2, 5], torch.tensor([0.1, 0.0, 0.02]))
    img = build("zero", n_out=2, kind="image")(torch.rand(5, 3, 66, 200))
    assert img.shape == (5, 2) and torch.all(img == 0)
    with pytest.raises(ValueError, match="n_out"):
        build("zero", n_out=3, value=[0.0, 0.0])


def test_image_nets_give_two_outputs():
    torch.manual_seed(0)
    x = torch.rand(2, 3, 66, 200)
    for name in IMAGE_NETS:
        m = build(name).eval()
        assert m(x).shape == (2, 2)
    small = build("vision", input_hw=[64, 64], base_filters=8).eval()
    assert small(x).shape == (2, 2)
    assert small.preprocess(x).shape == (2, 3, 64, 64)
    assert build("pilotnet").flatten_features == 1152


def test_preprocess_normalises_with_its_buffers():
    m = build("pilotnet").eval()
    x = torch.full((1, 3, 66, 200), 0.75)
    torch.testing.assert_close(m.preprocess(x), torch.ones(1, 3, 66, 200))  # (0.75 - 0.5) / 0.25
    m.set_image_stats([0.25, 0.5, 0.75], [0.5, 0.5, 0.25])
    torch.testing.assert_close(m.preprocess(x)[0, :, 0, 0], torch.tensor([1.0, 0.5, 0.0]))
    assert "preprocess.mean" in m.state_dict() and "preprocess.std" in m.state_dict()
    with pytest.raises(ValueError):
        m.set_image_stats([0.5] * 3, [0.0, 1.0, 1.0])


def test_save_load_round_trip_gives_identical_outputs(tmp_path):
    m = _small("conv_lstm")
    meta = {"norm": {"inputs": {"speed_mps": {"mean": 5.0, "std": 2.0}}}, "epochs": 3}
    path = save(tmp_path / "m.pt", m, name="conv_lstm", config={"n_in": 2, "n_out": 3, **SMALL["conv_lstm"]},
                meta=meta)
    loaded = load(path)
    assert loaded.name == "conv_lstm" and loaded.meta == meta and loaded.path == path
    assert not loaded.module.training
    x = torch.randn(2, 9, 2)
    with torch.no_grad():
        torch.testing.assert_close(loaded.module(x)[0], m(x)[0], atol=0, rtol=0)
    v = build("vision", base_filters=4, head_units=8).eval()
    v.set_image_stats([0.4, 0.5, 0.6], [0.2, 0.3, 0.4])
    lv = load(save(tmp_path / "v.pt", v, name="vision", config={"base_filters": 4, "head_units": 8}, meta={}))
    img = torch.rand(2, 3, 66, 200)
    with torch.no_grad():
        torch.testing.assert_close(lv.module(img), v(img), atol=0, rtol=0)


def test_save_refuses_a_config_that_cannot_rebuild_the_weights(tmp_path):
    with pytest.raises(ValueError, match="do not fit"):
        save(tmp_path / "m.pt", _small("lstm5"), name="lstm5", config={}, meta={})
    with pytest.raises(ValueError, match="JSON"):
        save(tmp_path / "m.pt", _small("conv"), name="conv", config=SMALL["conv"], meta={"x": object()})
    assert not list(tmp_path.iterdir())


def test_bad_model_files_fail_naming_the_path(tmp_path):
    good = save(tmp_path / "good.pt", _small("conv"), name="conv", config=SMALL["conv"], meta={})
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "absent.pt")):
        load(tmp_path / "absent.pt")

    def bad(name: str, write, match: str) -> None:
        p = tmp_path / name
        write(p)
        with pytest.raises(ValueError, match=match) as info:
            load(p)
        assert str(info.value).startswith(str(p))

    bad("corrupt.pt", lambda p: p.write_bytes(b"not a torch file \x00\x01" * 50), "not a readable")
    half = good.read_bytes()[: good.stat().st_size // 2]
    bad("truncated.pt", lambda p: p.write_bytes(half), "not a readable")
    bad("foreign.pt", lambda p: torch.save({"a": 1}, p), "not an n2c model")
    obj = torch.load(good, weights_only=True)
    bad("future.pt", lambda p: torch.save({**obj, "format_version": 99}, p), "newer")
    bad("unknown.pt", lambda p: torch.save({**obj, "name": "lstm99"}, p), "unknown net 'lstm99'")
    bad("mismatch.pt", lambda p: torch.save({**obj, "config": {"channels": [4, 4, 4, 4, 4]}}, p),
        "do not match")
    bad("badconfig.pt", lambda p: torch.save({**obj, "config": {"nope": 1}}, p), "cannot build")
    shutil.copy(good, tmp_path / "copy.pt")
    assert load(tmp_path / "copy.pt").name == "conv"
