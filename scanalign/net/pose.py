"""Pose heads on warped normal and vertex maps: 1 Step, 2 Step and 3 Step (INV-Flow2PoseNet).

Every pose is T_1_from_0: V1 = R V0 + t, so that at each valid pixel x of view 0,
warped V1(x) = V1(x + F01) ~ R V0(x) + t and warped N1(x) ~ R N0(x).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from scanalign.geometry.torch_ops import euler_to_matrix, nearest_rotation
from scanalign.net.config import PoseNetConfig
from scanalign.net.layers import conv


@dataclass
class Pose:
    """T_1_from_0 of a batch: R (B, 3, 3), t (B, 3), in the maps' (unit-cube) space."""

    R: torch.Tensor
    t: torch.Tensor

    def apply(self, points: torch.Tensor) -> torch.Tensor:
        """R X + t for a point map (B, 3, H, W) -> (B, 3, H, W)."""
        return torch.einsum("bij,bjhw->bihw", self.R, points) + self.t[:, :, None, None]

    def then(self, correction: Pose) -> Pose:
        """This pose followed by `correction`: R^ = R~ R, t^ = R~ t + t~."""
        R_corr, t_corr = correction.R, correction.t
        return Pose(R_corr @ self.R, (R_corr @ self.t[:, :, None])[:, :, 0] + t_corr)

    def inverse(self) -> Pose:
        """T_0_from_1: R^T, -R^T t."""
        R_t = self.R.transpose(1, 2)
        return Pose(R_t, -(R_t @ self.t[:, :, None])[:, :, 0])


def mean_pose(*poses: Pose) -> Pose:
    """The mean of poses of a batch: the rotation nearest the mean of their R (chordal
    mean), the mean translation."""
    return Pose(nearest_rotation(sum(p.R for p in poses)), sum(p.t for p in poses) / len(poses))


class PoseRegressor(nn.Module):
    """[maps (B, C, H, W), validity (B, 1, H, W)] -> (B, outputs).

    Stride-2 convolutions, a mask-weighted global average, two fully connected layers.
    The last layer starts at zero, so every head starts at the identity pose.
    """

    def __init__(self, in_channels: int, outputs: int, config: PoseNetConfig):
        super().__init__()
        widths = (in_channels + 1, *config.channels)
        self.body = nn.Sequential(*(conv(a, b, 2) for a, b in zip(widths[:-1], widths[1:],
                                                                   strict=True)))
        self.fc = nn.Sequential(nn.Linear(widths[-1], config.hidden), nn.LeakyReLU(0.1),
                                nn.Linear(config.hidden, outputs))
        nn.init.zeros_(self.fc[-1].weight)
        nn.init.zeros_(self.fc[-1].bias)

    def forward(self, maps: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        feats = self.body(torch.cat([maps * mask, mask], 1))
        # Average over the cells in proportion to how much valid data each one saw.
        weight = F.adaptive_avg_pool2d(mask, feats.shape[-2:])
        pooled = (feats * weight).sum((2, 3)) / weight.sum((2, 3)).clamp_min(1e-6)
        return self.fc(pooled)


class OneStep(nn.Module):
    """Rotation (Euler angles) and translation jointly from [source, target] vertex maps."""

    def __init__(self, config: PoseNetConfig):
        super().__init__()
        self.regressor = PoseRegressor(6, 6, config)

    def forward(self, source: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> Pose:
        """source, target: (B, 3, H, W) with target ~ R source + t; mask: (B, 1, H, W)."""
        out = self.regressor(torch.cat([source, target], 1), mask)
        return Pose(euler_to_matrix(out[:, :3]), out[:, 3:])


class TwoStep(nn.Module):
    """Rotation from [N0, warped N1] (N1 = R N0), then t from [R V0, warped V1] (V1 = R V0 + t)."""

    def __init__(self, config: PoseNetConfig):
        super().__init__()
        self.rotation = PoseRegressor(6, 3, config)
        self.translation = PoseRegressor(6, 3, config)

    def forward(self, normals0, warped_normals1, vertices0, warped_vertices1, mask) -> Pose:
        """Maps (B, 3, H, W) of view 0 and warped view 1; mask (B, 1, H, W)."""
        R = euler_to_matrix(self.rotation(torch.cat([normals0, warped_normals1], 1), mask))
        rotated0 = Pose(R, torch.zeros_like(R[:, :, 0])).apply(vertices0)
        t = self.translation(torch.cat([rotated0, warped_vertices1], 1), mask)
        return Pose(R, t)


@dataclass
class PoseEstimates:
    """The three learned poses T_1_from_0 of a batch."""

    one_step: Pose
    two_step: Pose
    three_step: Pose


class PoseHeads(nn.Module):
    """1 Step, 2 Step and 3 Step (2 Step + a 1 Step correction on [R V0 + t, warped V1])."""

    def __init__(self, config: PoseNetConfig | None = None):
        super().__init__()
        self.config = config = config or PoseNetConfig()
        self.one_step = OneStep(config)
        self.two_step = TwoStep(config)
        self.correction = OneStep(config)

    def forward(self, normals0: torch.Tensor, warped_normals1: torch.Tensor,
                vertices0: torch.Tensor, warped_vertices1: torch.Tensor,
                mask: torch.Tensor) -> PoseEstimates:
        """normals0, vertices0: (B, 3, H, W) of view 0; warped_*1: view 1 sampled at
        x + F01, (B, 3, H, W); mask: (B, 1, H, W) valid in view 0 and in the warped view 1.
        """
        one = self.one_step(vertices0, warped_vertices1, mask)
        two = self.two_step(normals0, warped_normals1, vertices0, warped_vertices1, mask)
        # Warped V1 ~ R~ (R V0 + t) + t~: the correction is small, so predicted jointly.
        correction = self.correction(two.apply(vertices0), warped_vertices1, mask)
        return PoseEstimates(one, two, two.then(correction))
