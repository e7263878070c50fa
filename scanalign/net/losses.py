"""Training losses of INV-Flow2PoseNet (section "Coherent Learning", corrected in METHOD.md).

L = L_EPE + L_AE(1 Step) + L_AE(2 Step) + L_AE(3 Step) + L_TRANS(3 Step) + L_ROT(3 Step)
(+ optional Procrustes AE and rotation terms), every pose T_1_from_0: V1 = R V0 + t.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from scanalign.geometry.torch_ops import channel_norm, rotation_angle, warp
from scanalign.net.flow2pose import Flow2PoseOutput
from scanalign.net.pose import Pose

# The paper's multiscale weights alpha_l for the flow at stride 2**l (full resolution first).
PAPER_LEVEL_WEIGHTS = (0.001, 0.0025, 0.005, 0.01, 0.02, 0.08, 0.32)


@dataclass(frozen=True)
class LossWeights:
    """Weights of the joint loss; `levels[l]` weights the flow at stride 2**l."""

    levels: tuple[float, ...] = PAPER_LEVEL_WEIGHTS
    epe: float = 1.0
    ae_one_step: float = 1.0
    ae_two_step: float = 1.0
    ae_three_step: float = 1.0
    trans_three_step: float = 1.0
    rot_three_step: float = 1.0
    procrustes: float = 0.0


@dataclass
class LossTarget:
    """Ground truth of a batch.

    flow: (B, 2, H, W) F01 in pixels; flow_mask: (B, 1, H, W) {0, 1}, 1 where pixel x of
    view 0 is valid and visible in view 1; vertices0/1: (B, 3, H, W) in the unit cube;
    mask1: (B, 1, H, W) validity of view 1; R: (B, 3, 3), t: (B, 3) the true T_1_from_0.
    """

    flow: torch.Tensor
    flow_mask: torch.Tensor
    vertices0: torch.Tensor
    vertices1: torch.Tensor
    mask1: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor


@dataclass
class LossTerms:
    """Named scalar terms; `total` is what to backpropagate. `epe_full` (mean EPE in
    pixels at full resolution) and the Procrustes errors are reported even at weight 0."""

    total: torch.Tensor
    epe: torch.Tensor
    epe_full: torch.Tensor
    ae_one_step: torch.Tensor
    ae_two_step: torch.Tensor
    ae_three_step: torch.Tensor
    trans_three_step: torch.Tensor
    rot_three_step: torch.Tensor
    ae_procrustes: torch.Tensor
    rot_procrustes: torch.Tensor

    def scalars(self) -> dict[str, float]:
        """Every term as a float, e.g. for a metrics log."""
        return {name: value.item() for name, value in vars(self).items()}


def masked_epe(flow: torch.Tensor, flow_gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over valid pixels of ||F - F_gt||_2; (B, 2, H, W) x2, (B, 1, H, W) -> scalar."""
    epe = channel_norm(flow - flow_gt)
    return (epe * mask).sum() / mask.sum().clamp_min(1.0)


def downsample_flow(flow: torch.Tensor, mask: torch.Tensor, stride: int):
    """GT flow (B, 2, H, W) px + mask -> flow at 1/stride in its own pixels, and its mask.

    Masked average over each stride x stride cell, divided by the stride; a cell is
    valid when any of its pixels is. H and W must be multiples of the stride.
    """
    if stride == 1:
        return flow, mask
    weight = F.avg_pool2d(mask, stride)
    mean = F.avg_pool2d(flow * mask, stride) / weight.clamp_min(1e-6)
    return mean / stride, (weight > 0).to(mask.dtype)


def multiscale_epe(flows: list[torch.Tensor], strides: tuple[int, ...], flow_gt: torch.Tensor,
                   flow_mask: torch.Tensor, level_weights: tuple[float, ...] = PAPER_LEVEL_WEIGHTS):
    """sum_l alpha_l masked_epe(F_l, F_gt downsampled to level l).

    flows: (B, 2, Hp / s, Wp / s) per stride s (padded size, e.g. InvNetOutput.flows);
    flow_gt: (B, 2, H, W) pixels, flow_mask: (B, 1, H, W); the ground truth is padded
    (as invalid) on the bottom and right to the flows' padded size.
    """
    height, width = flows[-1].shape[-2] * strides[-1], flows[-1].shape[-1] * strides[-1]
    pads = (0, width - flow_gt.shape[-1], 0, height - flow_gt.shape[-2])
    flow_gt, flow_mask = F.pad(flow_gt, pads), F.pad(flow_mask, pads)
    total = flow_gt.new_zeros(())
    for flow, stride in zip(flows, strides, strict=True):
        gt, mask = downsample_flow(flow_gt, flow_mask, stride)
        total = total + level_weights[int(math.log2(stride))] * masked_epe(flow, gt, mask)
    return total


def alignment_error(pose: Pose, vertices0: torch.Tensor, target_vertices: torch.Tensor,
                    mask: torch.Tensor) -> torch.Tensor:
    """L_AE: mean over samples of the masked mean of ||R V0(x) + t - V1(x + F_gt)||.

    vertices0, target_vertices (V1 sampled at x + F_gt): (B, 3, H, W); mask (B, 1, H, W).
    """
    distance = channel_norm(pose.apply(vertices0) - target_vertices)
    per_sample = (distance * mask).sum((1, 2, 3)) / mask.sum((1, 2, 3)).clamp_min(1.0)
    return per_sample.mean()


def translation_error(pose: Pose, t_gt: torch.Tensor) -> torch.Tensor:
    """L_TRANS = mean over the batch of ||t - t_gt||; t_gt (B, 3)."""
    return (pose.t - t_gt).norm(dim=1).mean()


def rotation_error(pose: Pose, R_gt: torch.Tensor) -> torch.Tensor:
    """L_ROT = mean over the batch of the angle (radians) of R R_gt^T, by atan2(||u||, tr - 1)."""
    return rotation_angle(pose.R @ R_gt.transpose(1, 2)).mean()


def flow2pose_loss(output: Flow2PoseOutput, target: LossTarget,
                   weights: LossWeights | None = None) -> LossTerms:
    """The joint loss of a Flow2PoseNet forward against the ground truth."""
    w = weights or LossWeights()
    # V1(x + F_gt): the true correspondence of every valid view-0 pixel.
    target_vertices, inside = warp(target.vertices1, target.flow, target.mask1)
    mask = target.flow_mask * inside

    def ae(pose: Pose) -> torch.Tensor:
        return alignment_error(pose, target.vertices0, target_vertices, mask)

    epe = multiscale_epe(output.flows, output.strides, target.flow, target.flow_mask, w.levels)
    terms = dict(epe=epe, ae_one_step=ae(output.one_step), ae_two_step=ae(output.two_step),
                 ae_three_step=ae(output.three_step),
                 trans_three_step=translation_error(output.three_step, target.t),
                 rot_three_step=rotation_error(output.three_step, target.R))
    total = sum(getattr(w, name) * value for name, value in terms.items())
    proc_ae, proc_rot = ae(output.procrustes), rotation_error(output.procrustes, target.R)
    if w.procrustes > 0:
        total = total + w.procrustes * (proc_ae + proc_rot)
    else:  # reported only: a degenerate SVD gradient must not leak in as 0 * nan
        proc_ae, proc_rot = proc_ae.detach(), proc_rot.detach()
    with torch.no_grad():
        epe_full = masked_epe(output.flow, target.flow, target.flow_mask)
    return LossTerms(total=total, epe_full=epe_full, ae_procrustes=proc_ae,
                     rot_procrustes=proc_rot, **terms)
