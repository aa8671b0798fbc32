"""The paper's Conv controller (Sec. IV, ablation): five causal 1-D convolutions with ReLU, Dropout after
every two, and a per-step Linear + tanh. Causal (left padding only), so it can run as a streaming
controller."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pipeline.models.init import init_keras_
from pipeline.models.layers import CausalConvStack, State, TanhHead


class ConvNet(nn.Module):
    """forward(x [B, T, n_in], state) -> (y [B, T, n_out], state); state: each conv's left context."""

    kind = "sequence"

    def __init__(self, n_in: int = 2, n_out: int = 3, channels: Sequence[int] = (64, 64, 64, 64, 64),
                 kernel_size: int = 3, dropout: float = 0.2):
        super().__init__()
        if not channels:
            raise ValueError("ConvNet needs at least one convolution")
        self.n_in, self.n_out = int(n_in), int(n_out)
        self.convs = CausalConvStack(self.n_in, channels, kernel_size, dropout, dropout_every=2)
        self.head = TanhHead(self.convs.out_channels, self.n_out)
        init_keras_(self)

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        h, state = self.convs(x, state)
        return self.head(h), state
