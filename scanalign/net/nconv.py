"""Normalized convolution (Eldesokey et al.): masked pixels contribute nothing."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


class NConv2d(nn.Module):
    """Normalized convolution with non-negative kernels and propagated confidence.

    y = (K * (W . A)) / (K * W + eps) + b,   conf_out = (K * W) / sum(K),
    with K = softplus(raw) >= 0, so y at a pixel is a weighted average of the valid
    inputs around it; where no valid input is in reach, y = b.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3,
                 stride: int = 1, eps: float = 1e-8):
        super().__init__()
        self.raw = nn.Parameter(torch.randn(out_channels, in_channels, kernel_size, kernel_size)
                                * 0.5 - 1.0)
        self.bias = nn.Parameter(torch.zeros(out_channels))
        self.stride, self.padding, self.eps = stride, kernel_size // 2, eps

    def forward(self, x: torch.Tensor, conf: torch.Tensor):
        """x: (B, C, H, W); conf: (B, 1 or C, H, W) in [0, 1] -> (y, conf_out), (B, O, h, w)."""
        kernel = F.softplus(self.raw)
        conf = conf.expand_as(x)
        numer = F.conv2d(x * conf, kernel, stride=self.stride, padding=self.padding)
        denom = F.conv2d(conf, kernel, stride=self.stride, padding=self.padding)
        y = numer / (denom + self.eps) + self.bias.view(1, -1, 1, 1)
        conf_out = denom / kernel.sum(dim=(1, 2, 3)).view(1, -1, 1, 1)
        return y, conf_out
