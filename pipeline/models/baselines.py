"""Constant predictors, the floor every trained net must beat: "zero" (all zeros) and "mean" (the mean of
the training targets, given by the trainer). No trainable parameters: the value is a buffer."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pipeline.models.layers import State, Stats

KINDS = ("sequence", "image")
DEFAULT_N_OUT = {"sequence": 3, "image": 2}
DEFAULT_N_IN = {"sequence": 2, "image": 3}


class ConstantPredictor(nn.Module):
    """Predicts `value` everywhere.

    kind "sequence": forward(x [B, T, n_in], state) -> (value as [B, T, n_out], state); state is ().
    kind "image": forward(x [B, 3, H, W]) -> value as [B, n_out].
    n_out defaults to len(value), else 3 (sequence) / 2 (image); value defaults to zeros.
    """

    def __init__(self, n_out: int | None = None, value: Sequence[float] | float | None = None,
                 kind: str = "sequence", n_in: int | None = None):
        super().__init__()
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        self.kind = kind
        if value is None:
            n = DEFAULT_N_OUT[kind] if n_out is None else int(n_out)
            v = torch.zeros(n)
        else:
            v = torch.as_tensor(value, dtype=torch.float32).reshape(-1)
            if n_out is not None and v.numel() == 1:
                v = v.expand(int(n_out)).clone()
            if n_out is not None and v.numel() != int(n_out):
                raise ValueError(f"value has {v.numel()} entries, n_out is {n_out}")
        self.n_out = int(v.numel())
        self.n_in = DEFAULT_N_IN[kind] if n_in is None else int(n_in)
        self.register_buffer("value", v.to(torch.float32))

    def set_image_stats(self, mean: Stats, std: Stats) -> None:
        """No-op (a constant ignores its input): lets a trainer treat every image net alike."""

    def forward(self, x: torch.Tensor, state: State | None = None):
        if self.kind == "image":
            return self.value.to(x.dtype).expand(x.shape[0], self.n_out).clone()
        y = self.value.to(x.dtype).expand(x.shape[0], x.shape[1], self.n_out).clone()
        return y, () if state is None else state


def zero(n_out: int | None = None, kind: str = "sequence", n_in: int | None = None,
         value: Sequence[float] | float | None = None) -> ConstantPredictor:
    """The "zero" baseline: predicts 0 for every target; `value` is that zero in the net's output units
    (e.g. physical 0 in standardised target units for an image net), zeros if not given."""
    return ConstantPredictor(n_out=n_out, value=value, kind=kind, n_in=n_in)


def mean(value: Sequence[float] | float | None = None, kind: str = "sequence", n_out: int | None = None,
         n_in: int | None = None) -> ConstantPredictor:
    """The "mean" baseline: predicts `value`, the mean of the training targets (zeros if not given)."""
    return ConstantPredictor(n_out=n_out, value=value, kind=kind, n_in=n_in)
