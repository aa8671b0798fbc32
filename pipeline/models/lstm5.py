"""LSTM-5, the paper's N2C controller (Sec. III-A, Fig. 2): five stacked LSTM layers (300, 250, 100, 50, 20
units) and one fully connected layer with tanh, sequence to sequence: throttle, brake, torque at every step
from speed and steering angle."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pipeline.models.features import build_features, split_state
from pipeline.models.init import init_keras_
from pipeline.models.layers import StackedLSTM, State, TanhHead


class LSTM5(nn.Module):
    """Stacked LSTMs, then a per-step Linear + tanh.

    forward(x [B, T, n_in], state) -> (y [B, T, n_out], state).

    State: (h, c) of each layer, flat; None is the zero initial state (the paper's h0 = c0 = 0).
    """

    kind = "sequence"

    def __init__(self, n_in: int = 2, n_out: int = 3, units: Sequence[int] = (300, 250, 100, 50, 20),
                 features: dict | None = None):
        super().__init__()
        if not units:
            raise ValueError("LSTM5 needs at least one LSTM layer")
        self.n_in, self.n_out = int(n_in), int(n_out)
        self.features = build_features(self.n_in, features)
        n_seen = self.n_in if self.features is None else self.features.out_features
        self.lstm = StackedLSTM(n_seen, units)
        self.head = TanhHead(self.lstm.out_features, self.n_out)
        init_keras_(self)

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        f_state, state = split_state(state) if self.features is not None else (None, state)
        if self.features is not None:
            x, f_state = self.features(x, f_state)
        h, state = self.lstm(x, state)
        return self.head(h), (f_state or ()) + state
