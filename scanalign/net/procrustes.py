"""Closed-form pose from correspondences: weighted Kabsch / Procrustes, robust re-weighting."""

from __future__ import annotations

import torch

from scanalign.geometry.torch_ops import channel_norm, nearest_rotation, warp
from scanalign.net.pose import Pose


def weighted_procrustes(source: torch.Tensor, target: torch.Tensor,
                        weights: torch.Tensor) -> Pose:
    """(R, t) minimising sum_i w_i ||R p_i + t - q_i||^2; differentiable.

    source p, target q: (B, N, 3); weights: (B, N) >= 0. Kabsch: with the weighted
    cross-covariance H = sum_i w_i (p_i - p_mean)(q_i - q_mean)^T = U S V^T,
    R = V diag(1, 1, d) U^T with d = sign det(V U^T) (no reflection), t = q_mean - R p_mean.
    """
    w = weights / weights.sum(1, keepdim=True).clamp_min(1e-12)
    p_mean = (w[..., None] * source).sum(1)
    q_mean = (w[..., None] * target).sum(1)
    p, q = source - p_mean[:, None], target - q_mean[:, None]
    H = (w[..., None] * p).transpose(1, 2) @ q
    R = nearest_rotation(H.transpose(1, 2))  # V diag(1, 1, d) U^T
    return Pose(R, q_mean - (R @ p_mean[:, :, None])[:, :, 0])


def robust_procrustes(source: torch.Tensor, target: torch.Tensor, weights: torch.Tensor,
                      iterations: int = 3) -> Pose:
    """Weighted Procrustes, then `iterations` IRLS steps with Cauchy weights.

    source, target: (B, N, 3); weights: (B, N). Each step re-weights by
    w_i / (1 + (r_i / c)^2), r_i = ||R p_i + t - q_i||, c = the median residual of the
    points with w_i > 0; the robust factors are held constant (detached), as in IRLS.
    """
    pose = weighted_procrustes(source, target, weights)
    for _ in range(iterations):
        with torch.no_grad():
            residual = (source @ pose.R.transpose(1, 2) + pose.t[:, None] - target).norm(dim=-1)
            inlier = torch.where(weights > 0, residual, torch.nan)
            scale = torch.nan_to_num(inlier.nanmedian(dim=1).values, nan=1.0).clamp_min(1e-6)
            robust = 1.0 / (1.0 + (residual / scale[:, None]) ** 2)
        pose = weighted_procrustes(source, target, weights * robust)
    return pose


def forward_backward_weights(flow_01: torch.Tensor, flow_10: torch.Tensor,
                             sigma: float) -> torch.Tensor:
    """(B, 2, H, W) flows both ways -> (B, 1, H, W) weights 1 / (1 + (e / sigma)^2).

    e = ||F01(x) + F10(x + F01(x))|| is zero for a consistent, unoccluded pixel; pixels
    whose round trip leaves the image get weight 0. Weights are detached.
    """
    with torch.no_grad():
        back, inside = warp(flow_10, flow_01)
        error = channel_norm(flow_01 + back)
        return inside / (1.0 + (error / sigma) ** 2)


def pose_from_maps(vertices0: torch.Tensor, warped_vertices1: torch.Tensor,
                   weights: torch.Tensor, iterations: int = 3) -> Pose:
    """Robust Procrustes on the per-pixel correspondences V0(x) <-> warped V1(x).

    vertices0, warped_vertices1: (B, 3, H, W); weights: (B, 1, H, W) (validity x any
    confidence). Returns T_1_from_0 with warped V1 ~ R V0 + t.
    """
    source = vertices0.flatten(2).transpose(1, 2)
    target = warped_vertices1.flatten(2).transpose(1, 2)
    return robust_procrustes(source, target, weights.flatten(1), iterations)


def pose_from_both_directions(vertices0: torch.Tensor, warped_vertices1: torch.Tensor,
                              weights01: torch.Tensor, vertices1: torch.Tensor,
                              warped_vertices0: torch.Tensor, weights10: torch.Tensor,
                              iterations: int = 3) -> Pose:
    """Robust Procrustes on the correspondences of both flows, one solve: V0(x) <-> warped
    V1(x) = V1(x + F01(x)) for the pixels x of view 0 and warped V0(y) = V0(y + F10(y))
    <-> V1(y) for the pixels y of view 1.

    vertices0/1, warped_vertices1/0: (B, 3, H, W); weights01/10: (B, 1, H, W) (validity x
    forward-backward consistency of each direction). Returns T_1_from_0. The backward
    flow's errors are partly independent of the forward flow's, so the pose from both is
    steadier than from either (30-60 degree benchmark pairs within 5 degrees: 50 %
    forward only, 55 % both).
    """
    source = torch.cat([vertices0, warped_vertices0], 3).flatten(2).transpose(1, 2)
    target = torch.cat([warped_vertices1, vertices1], 3).flatten(2).transpose(1, 2)
    weights = torch.cat([weights01, weights10], 3).flatten(1)
    return robust_procrustes(source, target, weights, iterations)
