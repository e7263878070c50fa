"""Small building blocks shared by the flow and pose networks."""

from __future__ import annotations

import torch.nn as nn


def conv(in_channels: int, out_channels: int, stride: int = 1, kernel_size: int = 3,
         dilation: int = 1) -> nn.Sequential:
    """3x3 (by default) convolution + leaky ReLU(0.1), 'same' padding."""
    padding = dilation * (kernel_size // 2)
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, kernel_size, stride, padding, dilation),
        nn.LeakyReLU(0.1, inplace=True),
    )
