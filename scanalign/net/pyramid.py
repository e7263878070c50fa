"""Feature pyramids (PWC-style): stride-2 convolutions, one pyramid per input."""

from __future__ import annotations

import torch
import torch.nn as nn

from scanalign.net.layers import conv
from scanalign.net.nconv import NConv2d


class FeaturePyramid(nn.Module):
    """Input (B, C, H, W) -> features at strides 2, 4, ..., 2**L, widths `channels`.

    With `masked`, the first layer is a normalized convolution driven by the validity
    mask, so invalid pixels (no depth) contribute nothing to any feature; its mean
    propagated confidence is fed on as an extra channel.
    """

    def __init__(self, in_channels: int, channels: tuple[int, ...], masked: bool):
        super().__init__()
        first = channels[0]
        self.masked = masked
        self.stem = NConv2d(in_channels, first, stride=2) if masked else conv(in_channels, first, 2)
        self.stem_out = conv(first + int(masked), first)
        self.levels = nn.ModuleList(
            nn.Sequential(conv(c_in, c_out, 2), conv(c_out, c_out))
            for c_in, c_out in zip(channels[:-1], channels[1:], strict=True)
        )

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> list[torch.Tensor]:
        """x: (B, C, H, W); mask: (B, 1, H, W) {0, 1} (required when masked) -> L maps."""
        if self.masked:
            y, conf = self.stem(x, mask)
            y = torch.cat([nn.functional.leaky_relu(y, 0.1), conf.mean(1, keepdim=True)], 1)
        else:
            y = self.stem(x)
        feats = [self.stem_out(y)]
        for level in self.levels:
            feats.append(level(feats[-1]))
        return feats
