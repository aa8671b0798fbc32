"""The nets of the paper (LSTM-5, Conv-LSTM, Conv controllers; the image network; PilotNet) and constant
baselines, a registry that builds them by name, and the model file format (`save`, `load`).

Sequence nets: forward(x [B, T, n_in], state=None) -> (y [B, T, n_out] in tanh range, state), causal, with
a carried state for streaming. Image nets: forward(x [B, 3, H, W] RGB in [0, 1]) -> [B, n_out].
"""

from __future__ import annotations

from torch import nn

from pipeline.models.io import (
    BASELINES,
    CONTROLLER_NETS,
    FORMAT,
    FORMAT_VERSION,
    IMAGE_NETS,
    NETS,
    LoadedModel,
    build,
    load,
    save,
)

__all__ = ["BASELINES", "CONTROLLER_NETS", "FORMAT", "FORMAT_VERSION", "IMAGE_NETS", "NETS", "LoadedModel",
           "build", "count_parameters", "load", "save"]


def count_parameters(module: nn.Module) -> int:
    """The number of trainable parameters of `module`."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
