"""The paper's end-to-end image network (Sec. III-B, Fig. 3): a backbone of modules of op-blocks (3x3 conv,
batch norm, ReLU) each followed by 2x2 max pooling, filters doubling per module, then two fully connected
heads, SpeedHead and SteerHead. Output [B, 2] = (speed, steer) in normalised target units."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pipeline.models.init import init_keras_
from pipeline.models.layers import Preprocess, Stats


def _head(n_in: int, units: int, dropout: float) -> nn.Sequential:
    """A fully connected head: Linear -> BatchNorm1d -> ReLU (-> Dropout) -> Linear(1)."""
    layers: list[nn.Module] = [nn.Linear(n_in, units), nn.BatchNorm1d(units), nn.ReLU(inplace=True)]
    if dropout > 0:
        layers.append(nn.Dropout(dropout))
    layers.append(nn.Linear(units, 1))
    return nn.Sequential(*layers)


class VisionNet(nn.Module):
    """forward(x [B, 3, H, W] RGB in [0, 1]) -> [B, 2] (speed, steer), normalised.

    Preprocess resizes to `input_hw` (default: the stored 66x200 frame; the paper trains at 400x400) and
    standardises. The backbone ends in global average pooling, so any input_hw of at least
    2**n_modules pixels a side works. Convolutions have no bias (the batch norm after them has one).
    """

    kind = "image"
    n_in = 3

    def __init__(self, n_out: int = 2, input_hw: Sequence[int] = (66, 200), base_filters: int = 32,
                 n_modules: int = 3, blocks_per_module: int = 2, head_units: int = 64, dropout: float = 0.0):
        super().__init__()
        if int(n_out) != 2:
            raise ValueError(f"VisionNet predicts (speed, steer): n_out must be 2, got {n_out}")
        if n_modules < 1 or blocks_per_module < 1:
            raise ValueError("VisionNet needs n_modules >= 1 and blocks_per_module >= 1")
        self.n_out = 2
        self.preprocess = Preprocess(input_hw)
        if min(self.preprocess.input_hw) < 2 ** n_modules:
            raise ValueError(f"input_hw {list(input_hw)} is too small for {n_modules} 2x2 poolings")
        layers: list[nn.Module] = []
        c_in = 3
        for m in range(int(n_modules)):
            c_out = int(base_filters) * 2 ** m
            for _ in range(int(blocks_per_module)):
                layers += [nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out),
                           nn.ReLU(inplace=True)]
                c_in = c_out
            layers.append(nn.MaxPool2d(2))
        layers += [nn.AdaptiveAvgPool2d(1), nn.Flatten()]
        self.backbone = nn.Sequential(*layers)
        self.features = c_in
        self.speed_head = _head(c_in, int(head_units), float(dropout))
        self.steer_head = _head(c_in, int(head_units), float(dropout))
        init_keras_(self)

    def set_image_stats(self, mean: Stats, std: Stats) -> None:
        """Set the per-channel pixel mean/std (from training frames) used by Preprocess."""
        self.preprocess.set_stats(mean, std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.backbone(self.preprocess(x))
        return torch.cat([self.speed_head(f), self.steer_head(f)], dim=1)
