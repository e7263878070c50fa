"""Cost volume: cosine similarity of view-0 features with shifted view-1 features."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from scanalign.geometry.torch_ops import channel_norm


def normalise(feat: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> each channel minus its image mean, then unit length over channels.

    Removing the per-channel offsets (biases, mean brightness) spreads the cosines of
    the costs at initialisation, where they would all be close to one.
    """
    centred = feat - feat.mean((2, 3), keepdim=True)
    # Not F.normalize: its norm over the channels of an NCHW map is slow on the CPU.
    return centred / channel_norm(centred)


def cost_volume(feat0: torch.Tensor, feat1: torch.Tensor, max_displacement: int) -> torch.Tensor:
    """(B, C, H, W) x2 -> (B, (2r+1)^2, H, W) cosine costs, r = max_displacement.

    Channel k = (dy + r) (2r + 1) + (dx + r) holds <f0(x, y), f1(x + dx, y + dy)> on
    `normalise`d features (zero outside the image). Per vertical shift dy, one batched
    matrix product of each row of f0 with the shifted row of f1 gives every horizontal
    pairing, from which the 2r + 1 shifts are gathered. On the CPU that is 3-4 times
    faster than a loop over the (2r+1)^2 shifts, forward and backward (level 2 of a
    160x128 batch of 8: 39 against 186 ms): the product runs in BLAS, where the loop's
    sums over channels are strided reductions.
    """
    r = max_displacement
    batch, channels, height, width = feat0.shape
    span = 2 * r + 1
    rows0 = normalise(feat0).permute(0, 2, 3, 1).reshape(batch * height, width, channels)
    f1 = F.pad(normalise(feat1), (r, r, r, r))
    # Column x + dx of the padded row sits at x + dx + r: shift index j = dx + r.
    shifts = (torch.arange(width, device=feat0.device)[:, None]
              + torch.arange(span, device=feat0.device)[None]).expand(batch * height, width, span)
    costs = []
    for dy in range(span):
        rows1 = f1[:, :, dy:dy + height].permute(0, 2, 1, 3).reshape(
            batch * height, channels, width + 2 * r)
        costs.append(torch.bmm(rows0, rows1).gather(2, shifts))  # (B H, W, 2r+1)
    volume = torch.stack(costs, 2)  # (B H, W, dy, dx)
    return volume.reshape(batch, height, width, span * span).permute(0, 3, 1, 2).contiguous()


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
