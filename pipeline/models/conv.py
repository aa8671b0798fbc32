"""The paper's Conv controller (Sec. IV, ablation): five causal 1-D convolutions with ReLU, Dropout after
every two, and a per-step Linear + tanh. Causal (left padding only), so it can run as a streaming
controller."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pipeline.models.features import build_features, split_state
from pipeline.models.init import init_keras_
from pipeline.models.layers import CausalConvStack, State, TanhHead


class ConvNet(nn.Module):
    """forward(x [B, T, n_in], state) -> (y [B, T, n_out], state); state: each conv's left context."""

    kind = "sequence"

    def __init__(self, n_in: int = 2, n_out: int = 3, channels: Sequence[int] = (64, 64, 64, 64, 64),
                 kernel_size: int = 3, dropout: float = 0.2,
                 features: dict | None = None):
        super().__init__()
        if not channels:
            raise ValueError("ConvNet needs at least one convolution")
        self.n_in, self.n_out = int(n_in), int(n_out)
        self.features = build_features(self.n_in, features)
        n_seen = self.n_in if self.features is None else self.features.out_features
        self.convs = CausalConvStack(n_seen, channels, kernel_size, dropout, dropout_every=2)
        self.head = TanhHead(self.convs.out_channels, self.n_out)
        init_keras_(self)

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        f_state, state = split_state(state) if self.features is not None else (None, state)
        if self.features is not None:
            x, f_state = self.features(x, f_state)
        h, state = self.convs(x, state)
        return self.head(h), (f_state or ()) + state
