"""Keras-default weight initialisation for PyTorch layers, so the nets start where the paper's Keras ones did.

Glorot-uniform kernels with zero biases for Linear and Conv layers; for LSTMs Glorot-uniform input
weights, orthogonal recurrent weights and Keras' `unit_forget_bias` (1 on the forget gate).
"""

from __future__ import annotations

import torch
from torch import nn


@torch.no_grad()
def glorot_uniform_(weight: torch.Tensor) -> torch.Tensor:
    """Glorot (Xavier) uniform in place: U(-a, a), a = sqrt(6 / (fan_in + fan_out)), Keras' fans.

    For a Linear [out, in] weight fan_in = in, fan_out = out; for a conv weight [out, in, *k] both are
    multiplied by the kernel's size, as Keras computes them on its [*k, in, out] kernel.
    """
    return nn.init.xavier_uniform_(weight)


@torch.no_grad()
def keras_lstm_init_(lstm: nn.LSTM) -> nn.LSTM:
    """Keras' LSTM defaults on every layer/direction of `lstm`, in place.

    weight_ih [4h, in]: Glorot-uniform over the whole matrix (fan_in = in, fan_out = 4h, as Keras on its
    [in, 4h] kernel). weight_hh [4h, h]: orthogonal columns (W^T W = I_h; Keras' orthogonal [h, 4h]
    recurrent kernel transposed). Biases: Keras has one bias with 1 in the forget slice; PyTorch adds
    bias_ih + bias_hh, so bias_ih[h:2h] = 1 and everything else 0 (their sum is Keras' bias). Gate order
    i, f, g, o is the same in both.
    """
    h = lstm.hidden_size
    for name, p in lstm.named_parameters():
        if name.startswith("weight_ih"):
            nn.init.xavier_uniform_(p)
        elif name.startswith("weight_hh"):
            nn.init.orthogonal_(p)
        elif name.startswith("bias_ih"):
            p.zero_()
            p[h:2 * h] = 1.0
        elif name.startswith("bias_hh"):
            p.zero_()
        elif name.startswith("weight_hr"):  # projections (proj_size > 0): a plain kernel
            nn.init.xavier_uniform_(p)
    return lstm


@torch.no_grad()
def init_keras_(module: nn.Module) -> nn.Module:
    """Apply Keras' default initialisation to every Linear, Conv and LSTM inside `module`, in place.

    Batch-norm layers keep PyTorch's defaults (weight 1, bias 0), which are Keras' too.
    """
    for m in module.modules():
        if isinstance(m, nn.Linear | nn.Conv1d | nn.Conv2d | nn.Conv3d):
            glorot_uniform_(m.weight)
            if m.bias is not None:
                m.bias.zero_()
        elif isinstance(m, nn.LSTM):
            keras_lstm_init_(m)
    return module
