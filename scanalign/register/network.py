"""Pairwise poses from the network: crop + normalise (preprocess), Flow2PoseNet, and the
poses and flow mapped back to raw camera coordinates and full-resolution pixels."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from scanalign.errors import InputError
from scanalign.geometry.transforms import make_transform
from scanalign.net.flips import NO_FLIPS, Flip, flip_averaged
from scanalign.net.flow2pose import POSE_OUTPUTS
from scanalign.net.weights import load_weights, read_metadata
from scanalign.preprocess import decimated, flow_to_full, prepare_pair, reduction_factor
from scanalign.register.pair import PoseHypothesis
from scanalign.reproject import refine_by_reprojection
from scanalign.scan import View

WEIGHTS_ENV = "SCANALIGN_WEIGHTS"
REFINE_WEIGHTS_ENV = "SCANALIGN_REFINE_WEIGHTS"
PAIRS_PER_PASS = 8
"""Pairs in one batched network pass: on 2 CPU cores a batch of 7 costs 47 ms a pair
against 65 ms for one pair alone (160x128, with the backward flow)."""
SHIPPED_WEIGHTS = Path(__file__).resolve().parents[2] / "weights_train" / "flow2pose.safetensors"
SHIPPED_REFINE_WEIGHTS = SHIPPED_WEIGHTS.with_name("refine.safetensors")
"""The shipped weights' partner for the refined pose's passes: fine-tuned from them with
half the samples reprojected pairs (run t). As the passes' network they brought the clean
45-degree benchmark steps within 5 degrees from 87.5 to 90.0 % (three passes; 92.5 % with
four); as the first pose's they were worse (weights_train/README.md)."""
REFINED = "refined"
"""The Procrustes pose re-estimated on view 1 reprojected at it (reproject.py)."""
DEFAULT_HYPOTHESES = ("procrustes", "3step", REFINED)
"""The network poses that start ICP, in the order register_pair tries them until one
passes its verdict: Procrustes first (within 5 degrees on more benchmark pairs than
3 Step), then 3 Step, then the refined pose as a last resort, after FPFH + RANSAC: it
costs up to four more network passes, and on symmetric objects it can settle on a wrong twin
that passes the verdict (tried before FPFH + RANSAC, it lost 6 benchmark pairs that
FPFH + RANSAC had right and won 1). On a turntable `align` tries the common step between
3 Step and FPFH + RANSAC (pipeline._turntable_first)."""


def default_weights() -> Path:
    """$SCANALIGN_WEIGHTS (when set and not empty), else the weights shipped in weights_train/."""
    return Path(os.environ.get(WEIGHTS_ENV) or SHIPPED_WEIGHTS)


def require_weights(weights: Path | None) -> Path:
    """The weights file to run: `weights`, else `default_weights()`. Raises InputError
    when it is not a file, saying where its path came from (given, $SCANALIGN_WEIGHTS,
    or the shipped weights)."""
    path = Path(weights) if weights is not None else default_weights()
    if path.is_file():
        return path
    if weights is None and not os.environ.get(WEIGHTS_ENV):
        raise InputError(f"{path}: the shipped weights are missing; pass --weights or --pose none")
    raise _missing_weights(path, "" if weights is not None else f" (from ${WEIGHTS_ENV})")


def _missing_weights(path: Path, origin: str) -> InputError:
    problem = ("is a folder, not a weights file" if path.is_dir()
               else "not a file" if path.exists() else "no such weights file")
    return InputError(f"{path}{origin}: {problem}")


def refine_weights_for(weights: Path) -> Path:
    """The weights of the refined pose's passes beside `weights`: $SCANALIGN_REFINE_WEIGHTS,
    else for the shipped weights the shipped SHIPPED_REFINE_WEIGHTS, else `weights` itself."""
    if os.environ.get(REFINE_WEIGHTS_ENV):
        return Path(os.environ[REFINE_WEIGHTS_ENV])
    if Path(weights).resolve() == SHIPPED_WEIGHTS.resolve() and SHIPPED_REFINE_WEIGHTS.is_file():
        return SHIPPED_REFINE_WEIGHTS
    return Path(weights)


@dataclass
class NetworkEstimate:
    """Poses T_1_from_0 (4, 4) in raw camera coordinates per method name, and the flow
    F01 (H, W, 2) at the views' full resolution with its validity (H, W).

    refine(T) -> T re-estimated on reprojected views; it gives the REFINED pose when
    asked for (up to four more network passes, so not before).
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
            if name == REFINED:  # more network passes: deferred until ICP needs it
                hypotheses.append(PoseHypothesis(f"net-{name}", lambda: self.pose(REFINED),
                                                 last_resort=k > 0))
            else:
                hypotheses.append(PoseHypothesis(f"net-{name}", self.pose(name)))
        return hypotheses


class NetworkPoseEstimator:
    """Loads the weights once; `estimate(view0, view1)` per pair.

    path: the weights file (`require_weights`: `weights`, else $SCANALIGN_WEIGHTS, else
    the shipped ones); refine: whether the refined pose will be asked for; without it
    the refined pose's weights are neither looked for nor loaded, and its passes run on
    the first pose's.
    """

    def __init__(self, weights: Path | None = None, device: str = "cpu", refine: bool = True):
        self.path = path = require_weights(weights)
        self.model = _load(path, device)
        self.size = _network_size(path, read_metadata(path))
        self.refine_path = refine_weights_for(path) if refine else path
        self.refine_model = self.model
        if self.refine_path != path:
            if not self.refine_path.is_file():
                raise _missing_weights(self.refine_path, f" (from ${REFINE_WEIGHTS_ENV})")
            if _network_size(self.refine_path, read_metadata(self.refine_path)) != self.size:
                raise InputError(f"{self.refine_path}: made for another network resolution than {path}")
            self.refine_model = _load(self.refine_path, device)
        self.device = torch.device(device)

    def estimate(self, view0: View, view1: View, flips: tuple[Flip, ...] = NO_FLIPS) -> NetworkEstimate:
        return self.estimate_pairs([(view0, view1)], flips=flips)[0]

    def estimate_pairs(self, pairs: Sequence[tuple[View, View]],
                       on_pass: Callable[[int, int], None] | None = None,
                       flips: tuple[Flip, ...] = NO_FLIPS) -> list[NetworkEstimate]:
        """One estimate per pair (view0, view1), the pairs run PAIRS_PER_PASS at a time;
        on_pass(pairs done, pairs in all) after each pass. flips: the poses averaged over
        these image flips (net.flips; the refined pose's passes run unflipped)."""
        estimates = []
        for start in range(0, len(pairs), PAIRS_PER_PASS):
            chunk = pairs[start:start + PAIRS_PER_PASS]
            for (view0, view1), (poses, flow) in zip(chunk, self._forward(chunk, flips), strict=True):
                estimates.append(NetworkEstimate(poses, flow, view0.mask, self._refiner(view0, view1)))
            if on_pass is not None:
                on_pass(len(estimates), len(pairs))
        return estimates

    def _refiner(self, view0: View, view1: View) -> Callable[[np.ndarray], np.ndarray]:
        def refine(T_1_from_0: np.ndarray) -> np.ndarray:
            # The passes see the views at their network crops only: reprojecting at a
            # depth camera's full resolution cast 16 times the rays for the same input.
            factor = reduction_factor([view0, view1], self.size)
            return refine_by_reprojection(
                decimated(view0, factor), decimated(view1, factor), T_1_from_0,
                lambda a, b: self._forward([(a, b)], model=self.refine_model)[0][0]["procrustes"])
        return refine

    @torch.no_grad()
    def _forward(self, pairs: Sequence[tuple[View, View]], flips: tuple[Flip, ...] = NO_FLIPS,
                 model: torch.nn.Module | None = None,
                 ) -> list[tuple[dict[str, np.ndarray], np.ndarray]]:
        """One batched pass of `model` (None: the first pose's): per pair, the poses per
        method name (averaged over `flips`) and the flow F01 (H, W, 2) at the full
        resolution of its views."""
        prepared = [prepare_pair(view0, view1, self.size) for view0, view1 in pairs]

        def both(name: str) -> tuple[torch.Tensor, torch.Tensor]:
            t = torch.from_numpy(np.stack([getattr(p, name) for p in prepared])).to(self.device)
            # (P, 2, C, h, w) -> views 0 and 1, (P, C, h, w) each
            return tuple(v.contiguous(memory_format=torch.channels_last) for v in (t[:, 0], t[:, 1]))

        (i0, i1), (n0, n1), (v0, v1), (m0, m1) = map(both, ("image", "normals", "vertices", "mask"))
        model = model if model is not None else self.model
        out = flip_averaged(model, i0, i1, n0, n1, v0, v1, m0, m1, flips=flips)
        results = []
        for k, (pair, (view0, _)) in enumerate(zip(prepared, pairs, strict=True)):
            poses = {}
            for name, attr in POSE_OUTPUTS.items():
                pose = getattr(out, attr)
                T_norm = make_transform(pose.R[k].double().cpu().numpy(), pose.t[k].double().cpu().numpy())
                poses[name] = pair.normalisation.pose_to_raw(T_norm)
            flow_net = out.flow[k].permute(1, 2, 0).cpu().numpy()
            results.append((poses, flow_to_full(flow_net, pair.crop, view0.shape)))
        return results


class NetworkHypotheses:
    """The network's ICP start poses per pair, as `align_sequence` asks for them
    (`methods` in the order tried). `prepare(pairs)` runs the network on pairs known in
    advance in batches; a pair asked for afterwards, the same two view objects, takes
    its estimate from there, any other pair runs alone."""

    def __init__(self, estimator: NetworkPoseEstimator,
                 methods: tuple[str, ...] = DEFAULT_HYPOTHESES):
        self.estimator, self.methods = estimator, methods
        self._ready: dict[tuple[int, int], tuple[View, View, NetworkEstimate]] = {}

    def prepare(self, pairs: Sequence[tuple[View, View]],
                on_pass: Callable[[int, int], None] | None = None) -> None:
        estimates = self.estimator.estimate_pairs(pairs, on_pass)
        # Keyed by identity; the views are kept so that no other view takes their ids.
        self._ready = {(id(v0), id(v1)): (v0, v1, e) for (v0, v1), e in zip(pairs, estimates, strict=True)}

    def __call__(self, view0: View, view1: View) -> list[PoseHypothesis]:
        ready = self._ready.pop((id(view0), id(view1)), None)
        estimate = ready[2] if ready is not None else self.estimator.estimate(view0, view1)
        return estimate.hypotheses(self.methods)


def _load(path: Path, device: str) -> torch.nn.Module:
    # Channels-last convolutions: 10 % faster on the CPU (7 pairs at 160x128 with
    # the backward flow: 223 -> 200 ms on 2 cores), the flow the same to 5e-5 px.
    return load_weights(path, device=device).eval().to(memory_format=torch.channels_last)


def _network_size(path: Path, metadata: dict[str, str]) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in metadata.get("size", "160x128").split("x"))
    except ValueError:
        width = height = 0
    if width <= 0 or height <= 0:
        raise InputError(f"{path}: bad 'size' in its metadata: {metadata.get('size')!r}")
    return width, height
