"""Building blocks shared by the nets: streaming causal convolutions and LSTM stacks, the per-step
tanh head, and the image Preprocess module (resize + per-channel standardisation).

Streaming state is a flat tuple of tensors: running x[:, :k] and then x[:, k:] with the carried state
gives the same outputs as running x at once.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

State = tuple[torch.Tensor, ...]
Stats = Sequence[float] | torch.Tensor  # per-channel image statistics
FEW_STEPS = 4  # CausalConv1d computes up to this many time steps as a matmul (see _few_steps)


class CausalConv1d(nn.Module):
    """1-D convolution over time with left context only (output t sees inputs <= t).

    forward(x [B, C_in, T], state) -> (y [B, C_out, T], new_state). The state is the last
    (kernel_size - 1) * dilation input columns, [B, C_in, context]; None means zeros, which is the same
    as zero left padding of the whole sequence.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, dilation: int = 1):
        super().__init__()
        if kernel_size < 1 or dilation < 1:
            raise ValueError(f"kernel_size and dilation must be >= 1, got {kernel_size}, {dilation}")
        self.in_channels = int(in_channels)
        self.context = (int(kernel_size) - 1) * int(dilation)
        self.conv = nn.Conv1d(in_channels, out_channels, kernel_size, dilation=dilation)

    def initial_state(self, x: torch.Tensor) -> torch.Tensor:
        """The zero left context for a batch like `x` [B, C_in, T]."""
        return x.new_zeros(x.shape[0], self.in_channels, self.context)

    def forward(self, x: torch.Tensor, state: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        if state is None:
            state = self.initial_state(x)
        xp = torch.cat([state, x], dim=2) if self.context else x
        y = self._few_steps(xp, x.shape[2]) if x.shape[2] <= FEW_STEPS else self.conv(xp)
        return y, xp[:, :, xp.shape[2] - self.context:]

    def _few_steps(self, xp: torch.Tensor, t: int) -> torch.Tensor:
        """The convolution as one matmul over the unfolded taps: for streaming (a step or a few), where
        oneDNN's convolution costs ~10x more in set-up than the arithmetic."""
        conv = self.conv
        k, d = conv.kernel_size[0], conv.dilation[0]
        taps = xp.unfold(2, self.context + 1, 1)[..., ::d]  # [B, C_in, t, k]
        taps = taps.permute(0, 2, 1, 3).reshape(xp.shape[0], t, -1)
        w = conv.weight.reshape(conv.out_channels, self.in_channels * k)
        return F.linear(taps, w, conv.bias).transpose(1, 2)


class CausalConvStack(nn.Module):
    """Causal convolutions with ReLU on [B, T, C] sequences, a Dropout after every `dropout_every` of them.

    State: one left-context tensor per convolution."""

    def __init__(self, n_in: int, channels: Sequence[int], kernel_size: int = 3, dropout: float = 0.2,
                 dropout_every: int = 2):
        super().__init__()
        chans = [int(n_in), *(int(c) for c in channels)]
        pairs = zip(chans[:-1], chans[1:], strict=True)
        self.convs = nn.ModuleList(CausalConv1d(a, b, kernel_size) for a, b in pairs)
        self.dropout_after = frozenset(i for i in range(len(self.convs)) if (i + 1) % dropout_every == 0)
        self.dropout = nn.Dropout(dropout)
        self.out_channels = chans[-1]

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        if state is not None and len(state) != len(self.convs):
            raise ValueError(f"conv state has {len(state)} tensors, expected {len(self.convs)}")
        h = x.transpose(1, 2)
        new = []
        for i, conv in enumerate(self.convs):
            h, s = conv(h, None if state is None else state[i])
            h = F.relu(h)
            if i in self.dropout_after:
                h = self.dropout(h)
            new.append(s)
        return h.transpose(1, 2), tuple(new)


class StackedLSTM(nn.Module):
    """Separate single-layer nn.LSTM(batch_first=True) modules stacked on [B, T, C] sequences.

    State: (h_1, c_1, h_2, c_2, ...), each [1, B, units_i]; None means the zero initial state.
    """

    def __init__(self, n_in: int, units: Sequence[int]):
        super().__init__()
        sizes = [int(n_in), *(int(u) for u in units)]
        pairs = zip(sizes[:-1], sizes[1:], strict=True)
        self.lstms = nn.ModuleList(nn.LSTM(a, b, batch_first=True) for a, b in pairs)
        self.out_features = sizes[-1]

    def forward(self, x: torch.Tensor, state: State | None = None) -> tuple[torch.Tensor, State]:
        if state is not None and len(state) != 2 * len(self.lstms):
            raise ValueError(f"LSTM state has {len(state)} tensors, expected {2 * len(self.lstms)}")
        if 1 <= x.shape[1] <= FEW_STEPS:
            return self._few_steps(x, state)
        new: list[torch.Tensor] = []
        for i, lstm in enumerate(self.lstms):
            x, (h, c) = lstm(x, None if state is None else (state[2 * i], state[2 * i + 1]))
            new += (h, c)
        return x, tuple(new)

    def _few_steps(self, x: torch.Tensor, state: State | None) -> tuple[torch.Tensor, State]:
        """The same recurrence with torch.lstm_cell, step by step: for streaming, where nn.LSTM's
        per-call set-up costs ~4x the arithmetic of one step."""
        steps = list(x.unbind(1))
        new: list[torch.Tensor] = []
        for i, lstm in enumerate(self.lstms):
            if state is None:
                h = c = x.new_zeros(x.shape[0], lstm.hidden_size)
            else:
                h, c = state[2 * i][0], state[2 * i + 1][0]
            w = (lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0)
            for t, xt in enumerate(steps):
                h, c = torch.lstm_cell(xt, (h, c), *w)
                steps[t] = h
            new += (h.unsqueeze(0), c.unsqueeze(0))
        return torch.stack(steps, 1), tuple(new)


class TanhHead(nn.Module):
    """The per-time-step output layer: Linear then tanh, [B, T, C] -> [B, T, n_out] in [-1, 1]."""

    def __init__(self, n_in: int, n_out: int):
        super().__init__()
        self.linear = nn.Linear(n_in, n_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.linear(x))


class Preprocess(nn.Module):
    """Image input stage: bilinear resize to `input_hw` (identity at that size), then (x - mean) / std
    per channel. `mean`, `std` are buffers (saved with the weights), set from training frames; with
    `frames` > 1 the input stacks that many RGB frames as channels and each takes the same RGB stats."""

    def __init__(self, input_hw: Sequence[int] = (66, 200), mean: Sequence[float] = (0.5, 0.5, 0.5),
                 std: Sequence[float] = (0.25, 0.25, 0.25), frames: int = 1):
        super().__init__()
        hw = tuple(int(v) for v in input_hw)
        if len(hw) != 2 or min(hw) < 1:
            raise ValueError(f"input_hw must be (height, width) > 0, got {list(input_hw)}")
        if int(frames) < 1:
            raise ValueError(f"frames must be >= 1, got {frames}")
        self.input_hw, self.frames = hw, int(frames)
        self.register_buffer("mean", torch.zeros(3))
        self.register_buffer("std", torch.ones(3))
        self.set_stats(mean, std)

    @torch.no_grad()
    def set_stats(self, mean: Stats, std: Stats) -> None:
        """Set the per-channel (RGB) mean and std of input pixels in [0, 1]."""
        m = torch.as_tensor(mean, dtype=torch.float32).reshape(-1)
        s = torch.as_tensor(std, dtype=torch.float32).reshape(-1)
        if m.numel() != 3 or s.numel() != 3:
            raise ValueError(f"image stats need 3 channels, got mean {m.tolist()} std {s.tolist()}")
        if not (bool(torch.isfinite(m).all()) and bool(torch.isfinite(s).all()) and bool((s > 0).all())):
            raise ValueError(f"image stats must be finite, std > 0: mean {m.tolist()} std {s.tolist()}")
        self.mean.copy_(m)
        self.std.copy_(s)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = 3 * self.frames
        if x.dim() != 4 or x.shape[1] != c:
            raise ValueError(f"expected images [B, {c}, H, W], got {list(x.shape)}")
        if tuple(x.shape[-2:]) != self.input_hw:
            x = F.interpolate(x, size=self.input_hw, mode="bilinear", align_corners=False, antialias=False)
        mean, std = self.mean.repeat(self.frames), self.std.repeat(self.frames)
        return (x - mean.view(1, c, 1, 1)) / std.view(1, c, 1, 1)
