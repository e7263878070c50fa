"""Pairwise poses from the network: crop + normalise (preprocess), Flow2PoseNet, and the
poses and flow mapped back to raw camera coordinates and full-resolution pixels."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from scanalign.errors import InputError
from scanalign.geometry.transforms import make_transform
from scanalign.net.flow2pose import POSE_OUTPUTS
from scanalign.net.weights import load_weights, read_metadata
from scanalign.preprocess import flow_to_full, prepare_pair
from scanalign.register.pair import PoseHypothesis
from scanalign.scan import View

WEIGHTS_ENV = "SCANALIGN_WEIGHTS"
SHIPPED_WEIGHTS = Path(__file__).resolve().parents[2] / "weights_train" / "flow2pose.safetensors"
DEFAULT_HYPOTHESES = ("procrustes", "3step")
"""The network poses that start ICP, the better-measured first (Procrustes is within 5
degrees on more benchmark pairs than 3 Step); register_pair tries 3 Step only when ICP
from Procrustes fails its verdict."""


def default_weights() -> Path:
    """$SCANALIGN_WEIGHTS, else the weights shipped in weights_train/."""
    return Path(os.environ.get(WEIGHTS_ENV, SHIPPED_WEIGHTS))


@dataclass
class NetworkEstimate:
    """Poses T_1_from_0 (4, 4) in raw camera coordinates per method name, and the flow
    F01 (H, W, 2) at the views' full resolution with its validity (H, W)."""

    poses: dict[str, np.ndarray]
    flow01: np.ndarray
    flow_valid: np.ndarray

    def hypotheses(self, methods: tuple[str, ...] = DEFAULT_HYPOTHESES) -> list[PoseHypothesis]:
        """ICP start poses from these poses, in the order of `methods`."""
        return [PoseHypothesis(f"net-{name}", self.poses[name]) for name in methods]


class NetworkPoseEstimator:
    """Loads the weights once; `estimate(view0, view1)` per pair."""

    def __init__(self, weights: Path | None = None, device: str = "cpu"):
        path = Path(weights) if weights is not None else default_weights()
        self.model = load_weights(path, device=device).eval()
        self.size = _network_size(path, read_metadata(path))
        self.device = torch.device(device)

    @torch.no_grad()
    def estimate(self, view0: View, view1: View) -> NetworkEstimate:
        pair = prepare_pair(view0, view1, self.size)

        def both(arr: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
            t = torch.from_numpy(arr).to(self.device)
            return t[0:1], t[1:2]

        (i0, i1), (n0, n1), (v0, v1), (m0, m1) = map(
            both, (pair.image, pair.normals, pair.vertices, pair.mask))
        out = self.model(i0, i1, n0, n1, v0, v1, m0, m1, backward_flow=True)
        poses = {}
        for name, attr in POSE_OUTPUTS.items():
            pose = getattr(out, attr)
            T_norm = make_transform(pose.R[0].double().cpu().numpy(), pose.t[0].double().cpu().numpy())
            poses[name] = pair.normalisation.pose_to_raw(T_norm)
        flow_net = out.flow[0].permute(1, 2, 0).cpu().numpy()
        flow = flow_to_full(flow_net, pair.crop, view0.shape)
        return NetworkEstimate(poses, flow, view0.mask)

    def hypotheses(self, view0: View, view1: View,
                   methods: tuple[str, ...] = DEFAULT_HYPOTHESES) -> list[PoseHypothesis]:
        """ICP start poses from the network, best-measured method first."""
        return self.estimate(view0, view1).hypotheses(methods)


def _network_size(path: Path, metadata: dict[str, str]) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in metadata.get("size", "160x128").split("x"))
    except ValueError:
        raise InputError(f"{path}: bad 'size' in its metadata: {metadata.get('size')!r}") from None
    return width, height
