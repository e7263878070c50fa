"""Flow2PoseNet: INV-Net flow, warped maps, learned pose heads and the Procrustes pose."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn

from scanalign.geometry.torch_ops import warp
from scanalign.net.config import InvNetConfig, PoseNetConfig
from scanalign.net.invnet import InvNet, InvNetOutput
from scanalign.net.pose import Pose, PoseEstimates, PoseHeads, mean_pose
from scanalign.net.procrustes import (
    forward_backward_weights,
    pose_from_both_directions,
    pose_from_maps,
)

# The user-facing name of each pose in Flow2PoseOutput -> its attribute.
POSE_OUTPUTS = {"1step": "one_step", "2step": "two_step", "3step": "three_step",
                "procrustes": "procrustes"}


@dataclass
class Flow2PoseOutput:
    """Everything one forward predicts; every pose is T_1_from_0 (V1 = R V0 + t).

    flow: (B, 2, H, W) F01 in pixels; flows/strides: the multiscale flows (coarse to
    fine, padded size, pixels of their level) for the loss; flow_10: (B, 2, H, W) or
    None (only with `backward_flow`); valid: (B, 1, H, W) pixels valid in view 0 and in
    the warped view 1; poses in the normalised unit-cube space.
    """

    flow: torch.Tensor
    flows: list[torch.Tensor]
    strides: tuple[int, ...]
    flow_10: torch.Tensor | None
    valid: torch.Tensor
    one_step: Pose
    two_step: Pose
    three_step: Pose
    procrustes: Pose


class Flow2PoseNet(nn.Module):
    """INV-Net + 1/2/3 Step pose heads + robust weighted Procrustes on the same flow."""

    def __init__(self, flow_config: InvNetConfig | None = None,
                 pose_config: PoseNetConfig | None = None):
        super().__init__()
        self.flow_net = InvNet(flow_config)
        self.pose_heads = PoseHeads(pose_config)

    @property
    def flow_config(self) -> InvNetConfig:
        return self.flow_net.config

    @property
    def pose_config(self) -> PoseNetConfig:
        return self.pose_heads.config

    def forward(self, image0: torch.Tensor, image1: torch.Tensor, normals0: torch.Tensor,
                normals1: torch.Tensor, vertices0: torch.Tensor, vertices1: torch.Tensor,
                mask0: torch.Tensor, mask1: torch.Tensor, *, detach_flow: bool = False,
                backward_flow: bool = False) -> Flow2PoseOutput:
        """Inputs as `InvNet.forward` (vertices already in the unit cube).

        detach_flow: the pose heads see the flow without its gradient (early training:
        the pose losses then do not reach INV-Net). backward_flow: also predict F10 (one
        batched pass with the views swapped); each learned pose is then the mean of the
        two directions' poses, and the Procrustes pose takes the correspondences of both
        flows, weighted by forward-backward consistency.
        """
        flow_out, flow_10 = self._flows(image0, image1, normals0, normals1, vertices0,
                                        vertices1, mask0, mask1, backward_flow)
        flow = flow_out.flow.detach() if detach_flow else flow_out.flow
        # Warped N1(x) = N1(x + F01) ~ R N0(x), warped V1(x) ~ R V0(x) + t.
        warped_normals1, inside = warp(normals1, flow, mask1)
        warped_vertices1, _ = warp(vertices1, flow, mask1)
        valid = mask0 * inside
        poses = self.pose_heads(normals0, warped_normals1, vertices0, warped_vertices1, valid)
        iterations = self.pose_config.procrustes_iterations
        if flow_10 is None:
            procrustes = pose_from_maps(vertices0, warped_vertices1, valid, iterations)
        else:
            # The swapped pair (view 1 -> view 0) on the backward flow: warped N0(y) =
            # N0(y + F10) ~ R^T N1(y).
            warped_normals0, inside0 = warp(normals0, flow_10, mask0)
            warped_vertices0, _ = warp(vertices0, flow_10, mask0)
            valid10 = mask1 * inside0
            back = self.pose_heads(normals1, warped_normals0, vertices1, warped_vertices0, valid10)
            poses = _mean_with_inverse(poses, back)
            sigma = self.pose_config.fb_sigma
            procrustes = pose_from_both_directions(
                vertices0, warped_vertices1, valid * forward_backward_weights(flow, flow_10, sigma),
                vertices1, warped_vertices0, valid10 * forward_backward_weights(flow_10, flow, sigma),
                iterations)
        return Flow2PoseOutput(flow_out.flow, flow_out.flows, flow_out.strides, flow_10, valid,
                               poses.one_step, poses.two_step, poses.three_step, procrustes)

    def _flows(self, image0, image1, normals0, normals1, vertices0, vertices1, mask0, mask1,
               backward_flow: bool) -> tuple[InvNetOutput, torch.Tensor | None]:
        """F01 (as InvNetOutput) and, with `backward_flow`, F10 from the same batched pass."""
        if not backward_flow:
            return self.flow_net(image0, image1, normals0, normals1, vertices0, vertices1,
                                 mask0, mask1), None
        out = self.flow_net(image0, image1, normals0, normals1, vertices0, vertices1,
                            mask0, mask1, both_directions=True)
        batch = image0.shape[0]
        forward = InvNetOutput(out.flow[:batch], [f[:batch] for f in out.flows], out.strides)
        return forward, out.flow[batch:]


def _mean_with_inverse(poses: PoseEstimates, swapped: PoseEstimates) -> PoseEstimates:
    """Each learned pose averaged with the inverse of its pose for the swapped pair: the
    two err partly independently (3 Step AE on the 30-60 degree benchmark pairs: 0.055
    one way, 0.049 averaged)."""
    return PoseEstimates(*(mean_pose(getattr(poses, name), getattr(swapped, name).inverse())
                           for name in ("one_step", "two_step", "three_step")))
