"""NVIDIA's PilotNet (Bojarski et al., 2016, "End to End Learning for Self-Driving Cars"), the image
baseline: five convolutions and four fully connected layers on a 66x200 normalised image."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pipeline.models.init import init_keras_
from pipeline.models.layers import Preprocess, Stats

# (filters, kernel, stride) of the five convolutions, as in the paper's Fig. 4
CONVS = ((24, 5, 2), (36, 5, 2), (48, 5, 2), (64, 3, 1), (64, 3, 1))
FC_UNITS = (100, 50, 10)
ACTIVATIONS = {"elu": nn.ELU, "relu": nn.ReLU}


def conv_output_hw(input_hw: Sequence[int]) -> tuple[int, int]:
    """Height and width after PilotNet's unpadded convolutions (1 x 18 at 66 x 200)."""
    h, w = (int(v) for v in input_hw)
    for _, k, s in CONVS:
        h, w = (h - k) // s + 1, (w - k) // s + 1
    return h, w


class PilotNet(nn.Module):
    """forward(x [B, 3, H, W] RGB in [0, 1]) -> [B, n_out] (speed, steer), normalised.

    Preprocess resizes to `input_hw` (66x200, the paper's input) and standardises; the flattened conv
    features are 64 * 1 * 18 = 1152 there. Activation: ELU by default (the paper names none; ELU is the
    usual choice of its Keras reproductions), or "relu".
    """

    kind = "image"
    n_in = 3

    def __init__(self, n_out: int = 2, input_hw: Sequence[int] = (66, 200), activation: str = "elu"):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        act = ACTIVATIONS[activation]
        self.n_out = int(n_out)
        self.preprocess = Preprocess(input_hw)
        h, w = conv_output_hw(self.preprocess.input_hw)
        if h < 1 or w < 1:
            raise ValueError(f"input_hw {list(input_hw)} is too small for PilotNet's convolutions")
        layers: list[nn.Module] = []
        c_in = 3
        for c_out, k, s in CONVS:
            layers += [nn.Conv2d(c_in, c_out, k, stride=s), act()]
            c_in = c_out
        layers.append(nn.Flatten())
        self.convs = nn.Sequential(*layers)
        self.flatten_features = c_in * h * w
        fc: list[nn.Module] = []
        n = self.flatten_features
        for units in FC_UNITS:
            fc += [nn.Linear(n, units), act()]
            n = units
        fc.append(nn.Linear(n, self.n_out))
        self.fc = nn.Sequential(*fc)
        init_keras_(self)

    def set_image_stats(self, mean: Stats, std: Stats) -> None:
        """Set the per-channel pixel mean/std (from training frames) used by Preprocess."""
        self.preprocess.set_stats(mean, std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.convs(self.preprocess(x)))
