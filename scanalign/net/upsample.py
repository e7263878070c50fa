"""Texture-guided learned upsampling of a flow field by 2 (convex combination, RAFT)."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from scanalign.net.layers import conv


class GuidedUpsampler(nn.Module):
    """flow (B, 2, h, w) + guide (B, G, h, w) -> flow (B, 2, 2h, 2w), pixels of 2h x 2w.

    Each fine pixel is a convex combination of the 3x3 coarse neighbours of its parent,
    weights predicted from the guide (view-0 texture features), so flow edges follow
    image edges instead of being blurred as by bilinear upsampling.
    """

    def __init__(self, guide_channels: int, hidden: int):
        super().__init__()
        self.mask = nn.Sequential(conv(guide_channels, hidden), nn.Conv2d(hidden, 9 * 4, 1))

    def forward(self, flow: torch.Tensor, guide: torch.Tensor) -> torch.Tensor:
        batch, _, height, width = flow.shape
        weights = self.mask(guide).view(batch, 1, 9, 2, 2, height, width).softmax(dim=2)
        # F_fine = sum_k w_k (2 F_coarse)(neighbour k): the factor 2 converts to fine pixels.
        padded = F.pad(2.0 * flow, (1, 1, 1, 1), mode="replicate")
        neighbours = F.unfold(padded, 3).view(batch, 2, 9, 1, 1, height, width)
        fine = (weights * neighbours).sum(dim=2)  # (B, 2, 2, 2, h, w): sub-rows, sub-cols
        return fine.permute(0, 1, 4, 2, 5, 3).reshape(batch, 2, 2 * height, 2 * width)
