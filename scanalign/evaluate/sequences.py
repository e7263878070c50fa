"""Sequence evaluation: run `align` on a sequence with ground-truth poses and measure it.

Frames: data<k>.json's R, t map the ground-truth world to camera k, so view k's true
T_world_from_view is [R | t]^-1. `align` gives T_world_from_view in its own world (view
0's ground-truth frame or camera frame); before comparing world poses or the fused cloud
with the object's mesh (object.ply, in the ground-truth world) the two worlds are
aligned by `sequence_metrics.align_worlds` (rigid fit of the camera centres).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scanalign.errors import InputError, RegistrationError
from scanalign.evaluate.methods import load_network
from scanalign.evaluate.metrics import PoseErrors, pose_errors
from scanalign.evaluate.sequence_metrics import (
    SurfaceErrors,
    TrajectoryErrors,
    align_worlds,
    surface_errors,
    trajectory_errors,
)
from scanalign.geometry.transforms import apply, invert, make_transform, relative_pose
from scanalign.io.pointcloud import read_mesh
from scanalign.io.rgbd import DEFAULT_DEPTH_SCALE, is_rgbd_recording, read_scans
from scanalign.io.sequence import Sequence
from scanalign.pipeline import AlignOptions, AlignResult, align_sequence
from scanalign.preprocess import unit_cube_normalisation
from scanalign.register import GlobalOptions, RegisterOptions, object_size
from scanalign.register.network import NetworkHypotheses
from scanalign.scan import View

Progress = Callable[[str, int, int, str], None]
CLASSICAL = "classical: FPFH + RANSAC, ICP, pose graph"
CLASSICAL_WITH_STAGES = ("classical + scanalign stages: FPFH + RANSAC, ICP, pose graph, "
                         "turntable prior, joint refinement")


@dataclass(frozen=True)
class SequencePair:
    """One registered pair of the sequence (odometry, loop or skip edge) against the
    ground truth: errors of its T_target_from_source over the source view's points."""

    source: int
    target: int
    kind: str
    method: str
    registered: bool
    pruned: bool
    errors: PoseErrors


@dataclass(frozen=True)
class LoopDrift:
    """The pose of the last view relative to view 0 (the loop the turntable closes), as
    the chained odometry gives it (before the pose graph) and as `align` ends (after the
    pose graph and the joint refinement); None where that part of the result lacks one
    of the two views."""

    before: PoseErrors | None
    after: PoseErrors | None


@dataclass(frozen=True)
class SequenceEvaluation:
    """`align` on one sequence against its ground truth.

    estimator: what gave the pose hypotheses; trajectory: ATE of the final poses,
    trajectory_chained: of the chained odometry; surface: the fused cloud against
    object.ply (None without it); object_size and every length in scene units;
    seconds: the time `align` took.
    """

    folder: str
    n_views: int
    aligned_views: tuple[int, ...]
    estimator: str
    world: str
    loop_closed: bool
    object_size: float
    pairs: tuple[SequencePair, ...]
    trajectory: TrajectoryErrors
    trajectory_chained: TrajectoryErrors
    drift: LoopDrift
    surface: SurfaceErrors | None
    seconds: float
    warnings: tuple[str, ...]


def evaluate_sequence(folder: Path, weights: Path | None = None, seed: int = 0,
                      options: AlignOptions | None = None,
                      progress: Progress | None = None,
                      classical: bool = False, scanalign_stages: bool = False,
                      depth_scale: float = DEFAULT_DEPTH_SCALE) -> SequenceEvaluation:
    """Align the sequence in `folder` (network hypotheses when a weights file is found,
    else ICP from identity with the FPFH + RANSAC fallback) and measure the result.
    classical=True runs the strongest classical pipeline instead: FPFH + RANSAC for every
    pair, coarse-to-fine ICP, the pose graph with the loop edge (no network), without
    scanalign's turntable prior and joint refinement unless `scanalign_stages` (an
    ablation: what those stages do without the network). depth_scale: a recording's raw
    depth units per metre.

    Raises InputError naming the first data JSON without R, t (a recording without its
    trajectory .log), a damaged object.ply or a named weights file that is missing;
    RegistrationError when nothing aligns.
    """
    sequence = read_scans(Path(folder), depth_scale)
    check_sequence_ground_truth(sequence)
    # Read before the alignment: a damaged mesh is bad input, found before heavy work.
    mesh = read_mesh(sequence.mesh_path) if sequence.mesh_path is not None else None
    options = options or AlignOptions(register=RegisterOptions(global_=GlobalOptions(seed=seed)))
    if classical:
        # What a user would build with Open3D has neither the turntable prior nor the
        # joint refinement: they are scanalign's own.
        if not scanalign_stages:
            options = dataclasses.replace(options, turntable=None, joint=None)
        name = CLASSICAL_WITH_STAGES if scanalign_stages else CLASSICAL
        hypotheses, warnings = (lambda view0, view1: []), ()
    else:
        estimator, path = load_network(weights)
        if estimator is None and weights is not None:
            raise InputError(f"{path}: no such weights file")
        hypotheses = NetworkHypotheses(estimator) if estimator is not None else None
        name = f"network ({path})" if estimator is not None else "none: ICP from identity, FPFH fallback"
        warnings = () if estimator is not None else (f"{path}: no weights file; aligned without the network",)
    started = time.perf_counter()
    try:
        result = align_sequence(sequence.views, options, hypotheses, progress)
    except RegistrationError as err:
        # A sequence that does not align is a measured failure, not the end of a benchmark.
        return failed_alignment(sequence, name, time.perf_counter() - started, warnings + (str(err),))
    return measure_alignment(sequence, result, name, seed, warnings + result.warnings, mesh)


def check_sequence_ground_truth(sequence: Sequence) -> None:
    """InputError naming the first view's data JSON that has no R, t (for a recording:
    its missing trajectory)."""
    if sequence.folder is not None and is_rgbd_recording(sequence.folder):
        if not sequence.has_ground_truth:
            raise InputError(f"{sequence.folder}: has no trajectory .log (the camera poses), "
                             "which --gt needs")
        return
    for k, view in zip(sequence.view_ids, sequence.views):
        if not view.has_pose:
            raise InputError(f"{Path(sequence.folder) / f'data{k}.json'}: has no ground-truth "
                             "pose ('R' and 't'), which --gt needs")


def gt_world_poses(views: list[View]) -> dict[int, np.ndarray]:
    """view index -> true T_world_from_view (4, 4) = [R | t]^-1."""
    return {k: invert(make_transform(v.R, v.t)) for k, v in enumerate(views)}


def failed_alignment(sequence: Sequence, estimator: str, seconds: float,
                     warnings: tuple[str, ...]) -> SequenceEvaluation:
    """The evaluation of a sequence of which `align` aligned nothing: every view's error
    is infinite."""
    nothing = TrajectoryErrors(math.inf, math.inf, math.inf, 0, {})
    return SequenceEvaluation(
        folder=str(sequence.folder), n_views=len(sequence.views), aligned_views=(),
        estimator=estimator, world="none", loop_closed=False,
        object_size=object_size(sequence.views[0].points()), pairs=(),
        trajectory=nothing, trajectory_chained=nothing, drift=LoopDrift(None, None), surface=None,
        seconds=seconds, warnings=warnings)


def measure_alignment(sequence: Sequence, result: AlignResult, estimator: str, seed: int,
                      warnings: tuple[str, ...] = (),
                      mesh: tuple[np.ndarray, np.ndarray] | None = None) -> SequenceEvaluation:
    """Compare an AlignResult of `sequence` (views indexed 0..N-1) with its ground truth;
    mesh: (vertices, faces) of its object.ply, read here when not given."""
    views, size = sequence.views, result.object_size
    T_gt = gt_world_poses(views)
    pairs = tuple(SequencePair(p.source, p.target, p.kind, p.method, p.registered, p.pruned,
                               _relative_errors(views, p.source, p.target,
                                                p.T_target_from_source, size))
                  for p in result.pairs)
    drift = LoopDrift(_drift(views, result.T_world_chained, size),
                      _drift(views, result.T_world_from_view, size))
    surface = None
    if mesh is None and sequence.mesh_path is not None:
        mesh = read_mesh(sequence.mesh_path)
    if mesh is not None:
        A = align_worlds(result.T_world_from_view, T_gt)
        vertices, faces = mesh
        surface = surface_errors(apply(A, result.cloud.points.astype(np.float64)), vertices, faces,
                                 size, seed)
    return SequenceEvaluation(
        folder=str(sequence.folder), n_views=len(views), aligned_views=result.aligned_views,
        estimator=estimator, world=result.world, loop_closed=result.loop_closed,
        object_size=size, pairs=pairs,
        trajectory=trajectory_errors(result.T_world_from_view, T_gt, size),
        trajectory_chained=trajectory_errors(result.T_world_chained, T_gt, size),
        drift=drift, surface=surface, seconds=result.times.total, warnings=tuple(warnings))


def _relative_errors(views: list[View], source: int, target: int, T_target_from_source: np.ndarray,
                     size: float) -> PoseErrors:
    """PoseErrors of an estimated T_target_from_source over the source view's points."""
    vs, vt = views[source], views[target]
    T_gt = relative_pose(vs.R, vs.t, vt.R, vt.t)
    scale = unit_cube_normalisation(vs.points(), vt.points()).scale
    return pose_errors(T_target_from_source, T_gt, vs.points(), size, scale)


def _drift(views: list[View], T_world_from_view: dict[int, np.ndarray], size: float) -> PoseErrors | None:
    """Errors of T_0_from_last implied by world poses, or None if either view lacks one."""
    last = len(views) - 1
    if 0 not in T_world_from_view or last not in T_world_from_view:
        return None
    T_0_from_last = invert(T_world_from_view[0]) @ T_world_from_view[last]
    return _relative_errors(views, last, 0, T_0_from_last, size)


