"""The network alone on the turntable steps: each consecutive pair of a sequence (the
loop pair last -> first included), its poses before any ICP against the ground truth,
per turntable step size (the align issue's "within 5 degrees before ICP")."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scanalign.evaluate.sequences import check_sequence_ground_truth
from scanalign.geometry.transforms import relative_pose, rotation_error_deg
from scanalign.io.sequence import read_sequence
from scanalign.register.network import REFINED, NetworkPoseEstimator

STEP_METHODS = ("3step", "procrustes", REFINED)
BEST_OF = ("3step", "procrustes")
"""The issue's "better of 3 Step and Procrustes", counted per pair as well."""
WITHIN_DEG = 5.0


@dataclass(frozen=True)
class NetworkStep:
    """One pair source -> target of a sequence with `n_views` views: the rotation error
    (deg) of each network pose in STEP_METHODS."""

    sequence: str
    n_views: int
    source: int
    target: int
    rre_deg: dict[str, float]


def network_steps(folder: Path, estimator: NetworkPoseEstimator) -> list[NetworkStep]:
    """The network's poses for every consecutive pair of the sequence in `folder`."""
    sequence = read_sequence(Path(folder))
    check_sequence_ground_truth(sequence)
    views, steps = sequence.views, []
    for source in range(len(views)):
        target = (source + 1) % len(views)
        v0, v1 = views[source], views[target]
        R_gt = relative_pose(v0.R, v0.t, v1.R, v1.t)[:3, :3]
        estimate = estimator.estimate(v0, v1)
        errors = {name: rotation_error_deg(estimate.pose(name)[:3, :3], R_gt) for name in STEP_METHODS}
        steps.append(NetworkStep(Path(folder).name, len(views), source, target, errors))
    return steps


def within_pct(steps: Sequence[NetworkStep], methods: tuple[str, ...]) -> float:
    """% of the steps where the best of `methods` is within WITHIN_DEG."""
    hits = [min(s.rre_deg[m] for m in methods) < WITHIN_DEG for s in steps]
    return 100.0 * float(np.mean(hits)) if hits else float("nan")


def median_deg(steps: Sequence[NetworkStep], method: str) -> float:
    return float(np.median([s.rre_deg[method] for s in steps])) if steps else float("nan")
