"""The paper's Conv-LSTM controller (Sec. IV, ablation): two causal 1-D convolutions with ReLU, Dropout after
them, four stacked LSTM layers and a per-step Linear + tanh."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pipeline.models.features import build_features, split_state
from pipeline.models.init import init_keras_
from pipeline.models.layers import CausalConvStack, StackedLSTM, State, TanhHead


class ConvLSTM(nn.Module):
    """forward(x [B, T, n_in], state) -> (y [B, T, n_out], state).

    State: the feature layer's (with `features`), the convolutions' left contexts, then (h, c) of each
    LSTM layer, as one flat tuple.
    """

    kind = "sequence"

    def __init__(self, n_in: int = 2, n_out: int = 3, conv_channels: Sequence[int] = (64, 64),
                 kernel_size: int = 3, dropout: float = 0.2, units: Sequence[int] = (128, 100, 50, 20),
                 features: dict | None = None):
        super().__init__()
        if not conv_channels or not units:
            raise ValueError("ConvLSTM needs at least one convolution and one LSTM layer")
        self.n_in, self.n_out = int(n_in), int(n_out)
        self.features = build_features(self.n_in, features)
        n_seen = self.n_in if self.features is None else self.features.out_features
        self.convs = CausalConvStack(n_seen, conv_channels, kernel_size, dropout,
                                     dropout_every=len(conv_channels))
        self.lstm = StackedLSTM(self.convs.out_channels, units)
        self.head = TanhHead(self.lstm.out_features, self.n_out)
        self._n_conv = len(conv_channels)
        init_keras_(self)

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        f_state, state = split_state(state) if self.features is not None else (None, state)
        if self.features is not None:
            x, f_state = self.features(x, f_state)
        n = self._n_conv
        h, conv_state = self.convs(x, None if state is None else state[:n])
        h, lstm_state = self.lstm(h, None if state is None else state[n:])
        return self.head(h), (f_state or ()) + conv_state + lstm_state
