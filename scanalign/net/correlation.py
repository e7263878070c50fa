"""Cost volume: cosine similarity of view-0 features with shifted view-1 features."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def normalise(feat: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> each channel minus its image mean, then unit length over channels.

    Removing the per-channel offsets (biases, mean brightness) spreads the cosines of
    the costs at initialisation, where they would all be close to one.
    """
    centred = feat - feat.mean((2, 3), keepdim=True)
    # F.normalize's norm over the channels of an NCHW map is a strided reduction, 5-10x
    # slower on the CPU than this sum of squares (the same 1e-12 floor on the length).
    return centred * torch.rsqrt((centred * centred).sum(1, keepdim=True).clamp_min(1e-24))


def cost_volume(feat0: torch.Tensor, feat1: torch.Tensor, max_displacement: int) -> torch.Tensor:
    """(B, C, H, W) x2 -> (B, (2r+1)^2, H, W) cosine costs, r = max_displacement.

    Channel k = (dy + r) (2r + 1) + (dx + r) holds <f0(x, y), f1(x + dx, y + dy)> on
    `normalise`d features (zero outside the image). A loop over the shifts is the
    fastest form on the CPU (no unfold copy, no all-pairs product).
    """
    r = max_displacement
    _, _, height, width = feat0.shape
    f0 = normalise(feat0)
    f1 = F.pad(normalise(feat1), (r, r, r, r))
    costs = [(f0 * f1[:, :, dy:dy + height, dx:dx + width]).sum(1)
             for dy in range(2 * r + 1) for dx in range(2 * r + 1)]
    return torch.stack(costs, dim=1)


def cost_volume_reference(feat0: torch.Tensor, feat1: torch.Tensor,
                          max_displacement: int) -> torch.Tensor:
    """Naive per-pixel, per-shift form of `cost_volume`, for tests only."""
    r = max_displacement
    batch, _, height, width = feat0.shape
    f0, f1 = normalise(feat0), normalise(feat1)
    out = feat0.new_zeros(batch, (2 * r + 1) ** 2, height, width)
    for k in range((2 * r + 1) ** 2):
        dy, dx = k // (2 * r + 1) - r, k % (2 * r + 1) - r
        for y in range(height):
            for x in range(width):
                if 0 <= y + dy < height and 0 <= x + dx < width:
                    out[:, k, y, x] = (f0[:, :, y, x] * f1[:, :, y + dy, x + dx]).sum(1)
    return out
