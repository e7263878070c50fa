"""Differentiable geometry for the network: Euler angles, rotation angle, warping."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def channel_norm(x: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> (B, 1, H, W) Euclidean length over the channels.

    The same as x.norm(dim=1, keepdim=True), whose reduction over the strided channel
    axis of an NCHW map is about 10 times slower on the CPU, forward and backward (20
    against 2 ms on a 160x128 flow batch of 8). A zero vector gets gradient 0, as with
    norm().
    """
    return (x * x).sum(1, keepdim=True).clamp_min(1e-24).sqrt()


def nearest_rotation(M: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) -> the proper rotation nearest each M in the Frobenius norm:
    U diag(1, 1, d) V^T for M = U S V^T, d = sign det(U V^T) (no reflection).
    A 3x3 SVD in float64 costs nothing and keeps the backward stable."""
    U, _, Vh = torch.linalg.svd(M.double())
    d = torch.where(torch.det(U @ Vh) < 0, -1.0, 1.0).to(U.dtype)
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    return (U @ D @ Vh).to(M.dtype)


def euler_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """R = Rx(theta) Ry(rho) Rz(phi); angles (B, 3) radians -> (B, 3, 3)."""
    theta, rho, phi = angles.unbind(-1)
    cx, sx, cy, sy, cz, sz = (theta.cos(), theta.sin(), rho.cos(), rho.sin(), phi.cos(), phi.sin())
    one, zero = torch.ones_like(theta), torch.zeros_like(theta)
    Rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1).view(-1, 3, 3)
    Ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).view(-1, 3, 3)
    Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1).view(-1, 3, 3)
    return Rx @ Ry @ Rz


def rotation_angle(R: torch.Tensor) -> torch.Tensor:
    """Angle in radians of (B, 3, 3) rotations: atan2(||u||, tr - 1) -> (B,)."""
    u = torch.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    trace = R.diagonal(dim1=-2, dim2=-1).sum(-1)
    # The epsilon keeps the gradient of ||u|| finite at the identity.
    return torch.atan2((u.pow(2).sum(-1) + 1e-12).sqrt(), trace - 1.0)


def warp(values: torch.Tensor, flow: torch.Tensor, mask: torch.Tensor | None = None):
    """Sample `values` of view 1 at x + flow (bilinear), giving a map on view 0's grid.

    values: (B, C, H, W) of view 1; flow: (B, 2, H, W) pixels, F01 (x, y);
    mask: (B, 1, H, W) validity of view 1 or None.
    Returns (warped (B, C, H, W), warped_mask (B, 1, H, W)). A warped pixel is valid
    only where all four bilinear neighbours are valid and inside the image, so
    invalid data never bleeds into valid pixels.
    """
    batch, _, height, width = values.shape
    ys, xs = torch.meshgrid(
        torch.arange(height, dtype=flow.dtype, device=flow.device),
        torch.arange(width, dtype=flow.dtype, device=flow.device),
        indexing="ij",
    )
    gx = (xs + flow[:, 0]) * (2.0 / max(width - 1, 1)) - 1.0
    gy = (ys + flow[:, 1]) * (2.0 / max(height - 1, 1)) - 1.0
    grid = torch.stack([gx, gy], dim=-1)
    if mask is None:
        mask = torch.ones_like(values[:, :1])
    sampled = F.grid_sample(values * mask, grid, mode="bilinear", padding_mode="zeros",
                            align_corners=True)
    weight = F.grid_sample(mask, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    valid = (weight > 0.999).to(values.dtype)
    return sampled * valid, valid
