"""Pairwise poses from the network: crop + normalise (preprocess), Flow2PoseNet, and the
poses and flow mapped back to raw camera coordinates and full-resolution pixels."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from scanalign.errors import InputError
from scanalign.geometry.transforms import make_transform
from scanalign.net.flow2pose import POSE_OUTPUTS
from scanalign.net.weights import load_weights, read_metadata
from scanalign.preprocess import flow_to_full, prepare_pair
from scanalign.register.pair import PoseHypothesis
from scanalign.reproject import refine_by_reprojection
from scanalign.scan import View

WEIGHTS_ENV = "SCANALIGN_WEIGHTS"
SHIPPED_WEIGHTS = Path(__file__).resolve().parents[2] / "weights_train" / "flow2pose.safetensors"
REFINED = "refined"
"""The Procrustes pose re-estimated on view 1 reprojected at it (reproject.py)."""
DEFAULT_HYPOTHESES = ("procrustes", "3step", REFINED)
"""The network poses that start ICP, in the order register_pair tries them until one
passes its verdict: Procrustes first (within 5 degrees on more benchmark pairs than
3 Step), then 3 Step, then the refined pose as a last resort, after FPFH + RANSAC: it
costs two more network passes, and on symmetric objects it can settle on a wrong twin
that passes the verdict (tried before FPFH + RANSAC, it lost 6 benchmark pairs that
FPFH + RANSAC had right and won 1)."""


def default_weights() -> Path:
    """$SCANALIGN_WEIGHTS, else the weights shipped in weights_train/."""
    return Path(os.environ.get(WEIGHTS_ENV, SHIPPED_WEIGHTS))


@dataclass
class NetworkEstimate:
    """Poses T_1_from_0 (4, 4) in raw camera coordinates per method name, and the flow
    F01 (H, W, 2) at the views' full resolution with its validity (H, W).

    refine(T) -> T re-estimated on reprojected views; it gives the REFINED pose when
    asked for (two more network passes, so not before).
    """

    poses: dict[str, np.ndarray]
    flow01: np.ndarray
    flow_valid: np.ndarray
    refine: Callable[[np.ndarray], np.ndarray] = field(repr=False)

    def pose(self, name: str) -> np.ndarray:
        """The pose of one method (REFINED included)."""
        if name == REFINED:
            return self.refine(self.poses["procrustes"])
        return self.poses[name]

    def hypotheses(self, methods: tuple[str, ...] = DEFAULT_HYPOTHESES) -> list[PoseHypothesis]:
        """ICP start poses from these poses, in the order of `methods`. The refined one is
        computed only when ICP starts from it; after others it is a last resort, tried
        after FPFH + RANSAC (when the fallback is on)."""
        hypotheses = []
        for k, name in enumerate(methods):
            if name == REFINED:  # two more network passes: deferred until ICP needs it
                hypotheses.append(PoseHypothesis(f"net-{name}", lambda: self.pose(REFINED),
                                                 last_resort=k > 0))
            else:
                hypotheses.append(PoseHypothesis(f"net-{name}", self.pose(name)))
        return hypotheses


class NetworkPoseEstimator:
    """Loads the weights once; `estimate(view0, view1)` per pair."""

    def __init__(self, weights: Path | None = None, device: str = "cpu"):
        path = Path(weights) if weights is not None else default_weights()
        self.model = load_weights(path, device=device).eval()
        self.size = _network_size(path, read_metadata(path))
        self.device = torch.device(device)

    def estimate(self, view0: View, view1: View) -> NetworkEstimate:
        poses, flow = self._forward(view0, view1)

        def refine(T_1_from_0: np.ndarray) -> np.ndarray:
            return refine_by_reprojection(view0, view1, T_1_from_0,
                                          lambda a, b: self._forward(a, b)[0]["procrustes"])

        return NetworkEstimate(poses, flow, view0.mask, refine)

    @torch.no_grad()
    def _forward(self, view0: View, view1: View) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """One pass: the poses per method name and the flow F01 (H, W, 2) at full res."""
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
        return poses, flow_to_full(flow_net, pair.crop, view0.shape)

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
