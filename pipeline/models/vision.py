"""The paper's end-to-end image network (Sec. III-B, Fig. 3): a backbone of modules of op-blocks (3x3 conv,
batch norm, ReLU) each followed by 2x2 max pooling, filters doubling per module, then two fully connected
heads, SpeedHead and SteerHead. Output [B, 2] = (speed, steer) in normalised target units.

`VisionNet2` is the two-frame variant (not the paper's): frame t and frame t - frame_lag stacked as six
channels, so the road texture's motion between them, i.e. the speed, is in the input; one frame shows where
the road goes (steering) and what kind of road it is, never how fast the camera moves over it."""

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
    standardises. The backbone ends in average pooling to `pool_hw`: (1, 1), global average pooling,
    is the paper's set-up (any input_hw of at least 2**n_modules pixels a side works); a larger grid
    keeps where in the frame a feature is (where the road bends), which the heads then see flattened.
    Convolutions have no bias (the batch norm after them has one). `frames` > 1 stacks that many RGB
    frames as channels (x [B, 3 * frames, H, W], the newest first), `frame_lag` camera frames apart.
    """

    kind = "image"
    n_in = 3

    def __init__(self, n_out: int = 2, input_hw: Sequence[int] = (66, 200), base_filters: int = 32,
                 n_modules: int = 3, blocks_per_module: int = 2, head_units: int = 64, dropout: float = 0.0,
                 pool_hw: Sequence[int] = (1, 1), frames: int = 1, frame_lag: int = 0):
        super().__init__()
        if int(n_out) != 2:
            raise ValueError(f"VisionNet predicts (speed, steer): n_out must be 2, got {n_out}")
        if n_modules < 1 or blocks_per_module < 1:
            raise ValueError("VisionNet needs n_modules >= 1 and blocks_per_module >= 1")
        if int(frames) < 1 or (int(frames) > 1) != (int(frame_lag) > 0):
            raise ValueError(f"VisionNet: frames >= 1, and frame_lag > 0 exactly when frames > 1; got "
                             f"frames={frames}, frame_lag={frame_lag}")
        self.n_out, self.frames, self.frame_lag = 2, int(frames), int(frame_lag)
        self.n_in = 3 * self.frames
        self.preprocess = Preprocess(input_hw, frames=self.frames)
        if min(self.preprocess.input_hw) < 2 ** n_modules:
            raise ValueError(f"input_hw {list(input_hw)} is too small for {n_modules} 2x2 poolings")
        pool = tuple(int(v) for v in pool_hw)
        if len(pool) != 2 or min(pool) < 1:
            raise ValueError(f"pool_hw must be (height, width) >= 1, got {list(pool_hw)}")
        layers: list[nn.Module] = []
        c_in = self.n_in
        for m in range(int(n_modules)):
            c_out = int(base_filters) * 2 ** m
            for _ in range(int(blocks_per_module)):
                layers += [nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out),
                           nn.ReLU(inplace=True)]
                c_in = c_out
            layers.append(nn.MaxPool2d(2))
        layers += [nn.AdaptiveAvgPool2d(pool), nn.Flatten()]
        self.backbone = nn.Sequential(*layers)
        self.features = c_in * pool[0] * pool[1]
        self.speed_head = _head(self.features, int(head_units), float(dropout))
        self.steer_head = _head(self.features, int(head_units), float(dropout))
        init_keras_(self)

    def set_image_stats(self, mean: Stats, std: Stats) -> None:
        """Set the per-channel pixel mean/std (from training frames) used by Preprocess."""
        self.preprocess.set_stats(mean, std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.backbone(self.preprocess(x))
        return torch.cat([self.speed_head(f), self.steer_head(f)], dim=1)


class VisionNet2(VisionNet):
    """VisionNet on two frames: t and t - frame_lag (camera frames), six channels (see VisionNet)."""

    def __init__(self, n_out: int = 2, input_hw: Sequence[int] = (66, 200), base_filters: int = 32,
                 n_modules: int = 3, blocks_per_module: int = 2, head_units: int = 64, dropout: float = 0.0,
                 pool_hw: Sequence[int] = (1, 1), frame_lag: int = 4):
        super().__init__(n_out, input_hw, base_filters, n_modules, blocks_per_module, head_units, dropout,
                         pool_hw, frames=2, frame_lag=frame_lag)
