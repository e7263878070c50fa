"""Pair-dataset evaluation: every method on the same pair scenes against the ground truth.

Per pair: the light mode, object and true rotation; the network's flow errors (visible
and occluded points) at the full resolution of the dataset images; for each method its
PoseErrors and time. `summary.summarise` turns the records into the tables' figures.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scanalign.errors import InputError
from scanalign.evaluate.methods import (
    METHOD_NAMES,
    METHODS,
    Method,
    PairContext,
    load_network,
    run_method,
)
from scanalign.evaluate.metrics import (
    FAILED,
    FlowErrors,
    PoseErrors,
    flow_errors,
    pose_errors,
    step_bin,
)
from scanalign.evaluate.summary import GroupSummary, summarise
from scanalign.geometry.transforms import relative_pose, rotation_angle_deg
from scanalign.io.dataset import SPLITS, list_scenes, scene_info
from scanalign.io.pairs import read_pair
from scanalign.io.paths import readable
from scanalign.io.views import read_view_meta
from scanalign.preprocess import unit_cube_normalisation
from scanalign.register import deterministic_open3d
from scanalign.register.network import WEIGHTS_ENV, NetworkPoseEstimator, default_weights
from scanalign.scan import PairScene

Progress = Callable[[str, int, int, str], None]
FLOW_RESOLUTION = ("full resolution of the dataset images (the network's flow mapped back "
                   "from its object crop, as `align` uses it)")


@dataclass(frozen=True)
class MethodOutcome:
    """One method on one pair: its errors (infinite when it failed), time and failure."""

    method: str
    errors: PoseErrors
    seconds: float
    error: str | None = None

    @property
    def failed(self) -> bool:
        return self.errors.failed


@dataclass(frozen=True)
class PairRecord:
    """One evaluated pair scene.

    scene: its folder; light: 'consistent' / 'inconsistent' (or 'unknown');
    angle_deg: the true rotation between the views; step_bin: its STEP_BINS_DEG bin;
    size: the object size (scene units); cube_scale: the unit-cube scale s;
    flow: the network's flow errors (None without the network or ground-truth flow).
    """

    scene: str
    object: str
    light: str
    angle_deg: float
    step_bin: int
    size: float
    cube_scale: float
    flow: FlowErrors | None
    outcomes: tuple[MethodOutcome, ...]


@dataclass(frozen=True)
class PairEvaluation:
    """Everything `eval` measured on a set of pairs.

    sources: the dataset folders (or lone pair scenes) the pairs came from;

    groups: summaries of all pairs, per light mode, per step bin and per (light, step
    bin), see `summary.summarise`; flow_resolution: which pixels EPE is measured in.
    """

    sources: tuple[str, ...]
    methods: tuple[str, ...]
    seed: int
    weights: str | None
    flow_resolution: str
    records: tuple[PairRecord, ...]
    groups: tuple[GroupSummary, ...]
    warnings: tuple[str, ...]

    def group(self, light: str = "all", step_bin: int | None = None) -> GroupSummary | None:
        return next((g for g in self.groups if g.light == light and g.step_bin == step_bin), None)


def evaluate_pairs(dataset_root: Path, split: str = "test", methods: Sequence[str] | None = None,
                   weights: Path | None = None, limit: int | None = None, seed: int = 0,
                   progress: Progress | None = None) -> PairEvaluation:
    """Evaluate `methods` (default all) on the first `limit` pair scenes of a split.

    weights: Flow2PoseNet weights (default: $SCANALIGN_WEIGHTS or the shipped ones);
    without them the network methods are left out with a warning, unless named.
    Raises InputError naming the file for a missing split or missing ground truth.
    """
    root = Path(dataset_root)
    if not root.is_dir():
        raise InputError(f"{root}: not a folder")
    if split not in SPLITS:
        raise InputError(f"--split {split}: a dataset's splits are {' and '.join(SPLITS)}")
    scenes = list_scenes(root, split)
    if not scenes:
        raise InputError(f"{root / split}: holds no pair scenes (00000/, 00001/, ...)")
    if limit is not None and limit < 1:
        raise InputError(f"--limit must be positive, got {limit}")
    return evaluate_scenes(scenes[:limit], methods, weights, seed, progress)


def evaluate_scenes(scenes: Sequence[Path], methods: Sequence[str] | None = None,
                    weights: Path | None = None, seed: int = 0,
                    progress: Progress | None = None) -> PairEvaluation:
    """Evaluate `methods` on the given pair scene folders (see `evaluate_pairs`)."""
    scenes = [Path(s) for s in scenes]
    check_ground_truth(scenes)
    chosen, estimator, weights_path, warnings = select_methods(methods, weights)
    report = progress or (lambda *args: None)
    records = []
    with deterministic_open3d():  # the same figures every run (register/threads.py)
        for i, folder in enumerate(scenes):
            records.append(evaluate_pair(read_pair(folder), chosen, estimator, seed, folder))
            report("pairs", i + 1, len(scenes), folder.name)
    names = tuple(m.name for m in chosen)
    sources = tuple(dict.fromkeys(str(s.parent.parent if s.parent.name in SPLITS else s)
                                  for s in scenes))
    return PairEvaluation(sources, names, seed, weights_path, FLOW_RESOLUTION, tuple(records),
                          summarise(records, names), tuple(warnings))


def check_ground_truth(scenes: Sequence[Path]) -> None:
    """InputError naming the first data JSON without R and t (before any heavy work)."""
    for folder in scenes:
        for k in (0, 1):
            if "R" not in read_view_meta(folder, k):
                raise InputError(f"{folder / f'data{k}.json'}: has no ground-truth pose "
                                 "('R' and 't'), which --gt needs")


def select_methods(names: Sequence[str] | None, weights: Path | None):
    """(methods, estimator or None, weights path or None, warnings) for the names asked
    (None: all). Network methods without a weights file are an InputError when they or
    the weights are named, and left out with a warning when neither is."""
    wanted = list(names) if names else list(METHOD_NAMES)
    unknown = [n for n in wanted if n not in METHODS]
    if unknown:
        raise InputError(f"unknown method(s) {', '.join(unknown)} "
                         f"(choose from {', '.join(METHOD_NAMES)})")
    methods = [METHODS[n] for n in dict.fromkeys(wanted)]
    needing = [m.name for m in methods if m.needs_network]
    if not needing:
        return methods, None, None, []
    asked = names or weights is not None or os.environ.get(WEIGHTS_ENV)
    if not asked and not default_weights().is_file():
        warning = f"{readable(default_weights())}: no weights file; left out {', '.join(needing)}"
        return [m for m in methods if not m.needs_network], None, None, [warning]
    try:
        estimator, path = load_network(weights, refine=any(m.needs_refinement for m in methods))
    except InputError as err:
        raise InputError(f"{err}, which {', '.join(needing)} need") from None
    return methods, estimator, str(path), []


def evaluate_pair(pair: PairScene, methods: Sequence[Method],
                  estimator: NetworkPoseEstimator | None, seed: int, folder: Path) -> PairRecord:
    """Every method on one pair (the views must carry R, t)."""
    v0, v1 = pair.view0, pair.view1
    T_gt = relative_pose(v0.R, v0.t, v1.R, v1.t)
    context = PairContext(v0, v1, estimator, seed)
    # AE over the view-0 points with a ground-truth correspondence (all, without any).
    valid = pair.flow01.valid if pair.flow01 is not None and pair.flow01.valid.any() else v0.mask
    points0 = v0.vertices()[valid]
    scale = unit_cube_normalisation(v0.points(), v1.points()).scale
    outcomes = []
    for method in methods:
        run = run_method(method, context)
        errors = FAILED if run.T_1_from_0 is None else pose_errors(
            run.T_1_from_0, T_gt, points0, context.size, scale)
        outcomes.append(MethodOutcome(method.name, errors, run.seconds, run.error))
    info = scene_info(folder)
    angle = rotation_angle_deg(T_gt[:3, :3])
    return PairRecord(str(folder), info["object"], info["light"], angle, step_bin(angle),
                      context.size, scale, _network_flow(pair, context), tuple(outcomes))


def _network_flow(pair: PairScene, context: PairContext) -> FlowErrors | None:
    """The network's flow errors, if the network ran (or can run) and there is a GT flow."""
    if context.estimator is None or pair.flow01 is None:
        return None
    try:
        estimate = context.network()
    except Exception:  # the pose methods already report it as their failure
        return None
    dense = pair.flowdense01
    return flow_errors(estimate.flow01, pair.flow01.flow, pair.flow01.valid,
                       None if dense is None else dense.flow, None if dense is None else dense.valid)


def rotation_errors(evaluation: PairEvaluation, light: str = "all") -> dict[str, np.ndarray]:
    """method -> (N,) RRE in degrees (inf for failures) of the pairs of a light mode."""
    records = [r for r in evaluation.records if light in ("all", r.light)]
    return {name: np.array([o.errors.rre_deg for r in records for o in r.outcomes if o.method == name])
            for name in evaluation.methods}
