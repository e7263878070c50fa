"""INV-Net: light-resistant optical flow from images, normals and vertices (PWC-style)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from scanalign.geometry.torch_ops import warp
from scanalign.net.config import InvNetConfig
from scanalign.net.correlation import cost_volume
from scanalign.net.layers import conv
from scanalign.net.padding import InputPadder
from scanalign.net.pyramid import FeaturePyramid
from scanalign.net.upsample import GuidedUpsampler

# Per pyramid level: (image, normal, vertex) features of one view.
LevelFeatures = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


@dataclass
class InvNetOutput:
    """flow: (B, 2, H, W) F01 in pixels at the input size.

    flows: coarse to fine, flows[i] (B, 2, Hp / s_i, Wp / s_i) in pixels of its own
    level, s_i = strides[i], on the padded size (Hp, Wp); the last is full resolution.
    """

    flow: torch.Tensor
    flows: list[torch.Tensor]
    strides: tuple[int, ...]


class FlowEstimator(nn.Module):
    """Plain conv stack: (B, C_in, h, w) -> (flow update (B, 2, h, w), hidden (B, C, h, w))."""

    def __init__(self, in_channels: int, channels: tuple[int, ...]):
        super().__init__()
        widths = (in_channels, *channels)
        self.body = nn.Sequential(*(conv(a, b) for a, b in zip(widths[:-1], widths[1:],
                                                                strict=True)))
        self.head = nn.Conv2d(channels[-1], 2, 3, padding=1)

    def forward(self, x: torch.Tensor):
        hidden = self.body(x)
        return self.head(hidden), hidden


def check_pair_inputs(**maps: torch.Tensor) -> None:
    """Raise ValueError unless the maps of a pair share (B, H, W) and have their channels."""
    want = {"image": 1, "normals": 3, "vertices": 3, "mask": 1}
    ref = maps["image0"].shape
    for name, x in maps.items():
        channels = want[name.rstrip("01")]
        if x.dim() != 4 or x.shape[1] != channels or x.shape[0] != ref[0] or x.shape[2:] != ref[2:]:
            raise ValueError(f"{name} must be (B, {channels}, H, W) matching image0 {tuple(ref)},"
                             f" got {tuple(x.shape)}")


class InvNet(nn.Module):
    """INV-Net flow network; see `forward` for the inputs."""

    def __init__(self, config: InvNetConfig | None = None):
        super().__init__()
        self.config = config = config or InvNetConfig()
        self.pyramids = nn.ModuleList([
            FeaturePyramid(1, config.image_channels, masked=False),
            FeaturePyramid(3, config.normal_channels, masked=True),
            FeaturePyramid(3, config.vertex_channels, masked=True),
        ])
        costs = 3 * (2 * config.max_displacement + 1) ** 2
        self.estimators = nn.ModuleList(
            FlowEstimator(costs if level == config.levels else costs + self._width(level) + 2,
                          config.estimator_channels)
            for level in self._estimated_levels()
        )
        hidden = config.estimator_channels[-1]
        self.upsamplers = nn.ModuleList(
            GuidedUpsampler(hidden + config.image_channels[level - 1] + 4**level,
                            config.upsampler_channels)
            for level in range(config.finest_level, 0, -1)
        )

    def _width(self, level: int) -> int:
        """Channels of the three pyramids' features at `level`, together."""
        c = self.config
        return sum(w[level - 1] for w in (c.image_channels, c.normal_channels, c.vertex_channels))

    def _estimated_levels(self) -> range:
        """Pyramid levels with a flow estimator, coarsest first."""
        return range(self.config.levels, self.config.finest_level - 1, -1)

    def forward(self, image0: torch.Tensor, image1: torch.Tensor, normals0: torch.Tensor,
                normals1: torch.Tensor, vertices0: torch.Tensor, vertices1: torch.Tensor,
                mask0: torch.Tensor, mask1: torch.Tensor, *,
                both_directions: bool = False) -> InvNetOutput:
        """Flow F01 from view 0 to view 1: pixel x of view 0 lies at x + F01 in view 1.

        image0/1: (B, 1, H, W) grey values in [0, 1];
        normals0/1: (B, 3, H, W) unit camera-frame normals, 0 where invalid;
        vertices0/1: (B, 3, H, W) vertices normalised to the unit cube by the caller
        (preprocessing), 0 where invalid; mask0/1: (B, 1, H, W) float validity {0, 1}.
        Any H, W: the maps are padded to a multiple of `config.stride` and cropped back.
        both_directions: the output has batch 2B, F01 then F10, from one pass whose
        pyramids see each view once (the same as a pass on the pair and its swap).
        """
        check_pair_inputs(image0=image0, image1=image1, normals0=normals0, normals1=normals1,
                          vertices0=vertices0, vertices1=vertices1, mask0=mask0, mask1=mask1)
        batch, _, height, width = image0.shape
        padder = InputPadder(height, width, self.config.stride)
        images = padder.pad(torch.cat([image0, image1]), mode="replicate")
        feats0, feats1 = self._features(padder, images, torch.cat([normals0, normals1]),
                                        torch.cat([vertices0, vertices1]),
                                        torch.cat([mask0, mask1]), batch, both_directions)
        flows, hidden = self._coarse_to_fine(feats0, feats1)
        flows += self._upsample(flows[-1], hidden, feats0,
                                images if both_directions else images[:batch])
        strides = tuple(2**level for level in range(self.config.levels, -1, -1))
        return InvNetOutput(flow=padder.unpad(flows[-1]), flows=flows, strides=strides)

    def _features(self, padder: InputPadder, images, normals, vertices, masks, batch: int,
                  both_directions: bool):
        """Both views stacked on the batch -> per level (image, normal, vertex) per view;
        with `both_directions`, the source side is [view 0; view 1] and the target side
        the same features swapped, [view 1; view 0]."""
        masks = padder.pad(masks)
        levels = list(zip(self.pyramids[0](images),
                          self.pyramids[1](padder.pad(normals), masks),
                          self.pyramids[2](padder.pad(vertices), masks), strict=True))
        if both_directions:
            feats1 = [tuple(torch.cat([f[batch:], f[:batch]]) for f in level) for level in levels]
            return [tuple(level) for level in levels], feats1
        feats0 = [tuple(f[:batch] for f in level) for level in levels]
        feats1 = [tuple(f[batch:] for f in level) for level in levels]
        return feats0, feats1

    def _costs(self, feats0: LevelFeatures, feats1: LevelFeatures) -> list[torch.Tensor]:
        r = self.config.max_displacement
        return [cost_volume(a, b, r) for a, b in zip(feats0, feats1, strict=True)]

    def _coarse_to_fine(self, feats0: list[LevelFeatures], feats1: list[LevelFeatures]):
        """Flows at the estimated levels (coarsest first) and the finest estimator's hidden."""
        flows: list[torch.Tensor] = []
        for estimator, level in zip(self.estimators, self._estimated_levels(), strict=True):
            f0, f1 = feats0[level - 1], feats1[level - 1]
            # Level pixels per network flow unit (flow_scale full-resolution pixels).
            gain = self.config.flow_scale / 2**level
            if not flows:  # coarsest level: the flow from the cost volumes alone
                update, hidden = estimator(torch.cat(self._costs(f0, f1), 1))
                flows.append(gain * update)
                continue
            # Upsampled coarser flow, in pixels of this level: F_l = 2 up(F_{l+1}).
            up = 2.0 * F.interpolate(flows[-1], scale_factor=2, mode="bilinear",
                                     align_corners=False)
            warped1 = tuple(warp(f, up)[0] for f in f1)
            x = torch.cat([*self._costs(f0, warped1), *f0, up / gain], 1)
            update, hidden = estimator(x)
            flows.append(up + gain * update)  # F_l = up(F_{l+1}) + Delta_l
        return flows, hidden

    def _upsample(self, flow: torch.Tensor, hidden: torch.Tensor,
                  feats0: list[LevelFeatures], image0: torch.Tensor) -> list[torch.Tensor]:
        """Guided steps from the finest estimated level to full resolution (each x2)."""
        flows = []
        for upsampler, level in zip(self.upsamplers, range(self.config.finest_level, 0, -1),
                                    strict=True):
            size = feats0[level - 1][0].shape[-2:]
            context = F.interpolate(hidden, size=size, mode="bilinear", align_corners=False)
            # Texture guide: image features and the raw image folded to this level's grid.
            guide = torch.cat([context, feats0[level - 1][0],
                               F.pixel_unshuffle(image0, 2**level)], 1)
            flow = upsampler(flow, guide)
            flows.append(flow)
        return flows
