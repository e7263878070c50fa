"""Tiny tensors shared by the network tests, built here (no files)."""

from __future__ import annotations

import math

import torch

from scanalign.geometry.torch_ops import euler_to_matrix


def rotation_z(degrees: float) -> torch.Tensor:
    """(1, 3, 3) rotation about z."""
    a = math.radians(degrees)
    return torch.tensor([[[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0],
                          [0.0, 0.0, 1.0]]])


def random_pose(batch: int, seed: int = 0, dtype=torch.float32):
    """(R (B, 3, 3), t (B, 3)) with angles up to about 60 degrees."""
    g = torch.Generator().manual_seed(seed)
    angles = (torch.rand(batch, 3, generator=g) - 0.5) * 2.0
    return euler_to_matrix(angles).to(dtype), (0.3 * torch.randn(batch, 3, generator=g)).to(dtype)


def pair_inputs(batch: int = 2, height: int = 32, width: int = 40, seed: int = 0):
    """Random network inputs: image0/1, normals0/1, vertices0/1, mask0/1 as a dict."""
    g = torch.Generator().manual_seed(seed)

    def masked(channels: int, mask: torch.Tensor) -> torch.Tensor:
        return (torch.rand(batch, channels, height, width, generator=g) - 0.5) * mask

    mask0 = (torch.rand(batch, 1, height, width, generator=g) > 0.2).float()
    mask1 = (torch.rand(batch, 1, height, width, generator=g) > 0.2).float()
    return dict(image0=torch.rand(batch, 1, height, width, generator=g),
                image1=torch.rand(batch, 1, height, width, generator=g),
                normals0=masked(3, mask0), normals1=masked(3, mask1),
                vertices0=masked(3, mask0), vertices1=masked(3, mask1), mask0=mask0, mask1=mask1)
