"""Flip averaging at inference: the network's poses for a pair averaged over its four
image flips.

Flipping both views' maps left-right mirrors the scene in the camera frame (x -> -x),
up-down mirrors y, and both turn it half round the optical axis; with F = diag of the
flip's signs, a pose found on the flipped pair maps back by conjugation, R = F R' F,
t = F t'. The network errs partly independently on the four: on the 400 validation
pairs of held-out objects (shipped weights, median unit-cube AE) 3 Step 0.0572 plain,
0.0558 with the left-right flip, 0.0513 with all four; Procrustes 0.0501 / 0.0458 /
0.0448.
"""

from __future__ import annotations

import torch

from scanalign.net.flow2pose import Flow2PoseNet, Flow2PoseOutput
from scanalign.net.pose import Pose, mean_pose

Flip = tuple[float, float, float]
"""The signs (x, y, z) a flip puts on camera-frame coordinates; z is never flipped."""
ALL_FLIPS: tuple[Flip, ...] = ((1.0, 1.0, 1.0), (-1.0, 1.0, 1.0), (1.0, -1.0, 1.0), (-1.0, -1.0, 1.0))
NO_FLIPS: tuple[Flip, ...] = ALL_FLIPS[:1]


def flip_maps(maps: torch.Tensor, flip: Flip) -> torch.Tensor:
    """(B, C, H, W) maps as the flipped camera sees them: the image axes reversed where
    the flip negates x (width) or y (height); 3-channel maps (normals, vertices) get the
    flip's signs on their coordinates, 1-channel maps (image, mask) are only moved."""
    dims = [d for d, sign in ((3, flip[0]), (2, flip[1])) if sign < 0]
    flipped = torch.flip(maps, dims=dims) if dims else maps
    if maps.shape[1] == 3:
        flipped = flipped * torch.tensor(flip, dtype=maps.dtype, device=maps.device).view(1, 3, 1, 1)
    return flipped


def unflip_pose(pose: Pose, flip: Flip) -> Pose:
    """A pose (R (B, 3, 3), t (B, 3)) found on the flipped pair, in the unflipped frame."""
    signs = torch.tensor(flip, dtype=pose.R.dtype, device=pose.R.device)
    return Pose(signs[:, None] * pose.R * signs[None, :], signs * pose.t)


@torch.no_grad()
def flip_averaged(model: Flow2PoseNet, image0: torch.Tensor, image1: torch.Tensor,
                  normals0: torch.Tensor, normals1: torch.Tensor, vertices0: torch.Tensor,
                  vertices1: torch.Tensor, mask0: torch.Tensor, mask1: torch.Tensor,
                  flips: tuple[Flip, ...] = ALL_FLIPS) -> Flow2PoseOutput:
    """The model's output for a batch of pairs (inputs as `Flow2PoseNet.forward`, with
    the backward flow), its poses averaged over `flips` run as one batch; the flows and
    validity are those of the unflipped pair, which `flips` must start with (NO_FLIPS:
    the model's output as it is). Raises ValueError otherwise."""
    if not flips or flips[0] != NO_FLIPS[0]:
        raise ValueError(f"flips must start with the identity {NO_FLIPS[0]}, got {flips}")
    maps = (image0, image1, normals0, normals1, vertices0, vertices1, mask0, mask1)
    if flips == NO_FLIPS:
        return model(*maps, backward_flow=True)
    stacked = [torch.cat([flip_maps(m, f) for f in flips]).contiguous(memory_format=torch.channels_last)
               for m in maps]
    out = model(*stacked, backward_flow=True)
    batch = image0.shape[0]

    def averaged(pose: Pose) -> Pose:
        return mean_pose(*(unflip_pose(Pose(R, t), f) for R, t, f
                           in zip(pose.R.split(batch), pose.t.split(batch), flips, strict=True)))

    first = slice(0, batch)
    return Flow2PoseOutput(out.flow[first], [f[first] for f in out.flows], out.strides,
                           out.flow_10[first], out.valid[first], averaged(out.one_step),
                           averaged(out.two_step), averaged(out.three_step), averaged(out.procrustes))
