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
from collections.abc import Sequence as SequenceABC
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
from scanalign.fuse import FuseOptions, fuse_views
from scanalign.geometry.transforms import apply, invert, make_transform, relative_pose
from scanalign.io.files import image_sha256s
from scanalign.io.pointcloud import PoseReport, read_mesh, read_pose_report
from scanalign.io.rgbd import DEFAULT_DEPTH_SCALE, is_rgbd_recording, read_scans, scan_depth_files
from scanalign.io.sequence import Sequence
from scanalign.isolate import Isolation
from scanalign.pipeline import (
    AlignOptions,
    AlignResult,
    StageTimes,
    align_sequence,
    check_views,
    loop_is_closed,
)
from scanalign.preprocess import unit_cube_normalisation
from scanalign.register import GlobalOptions, JointOptions, RegisterOptions, sequence_size
from scanalign.register.network import DEFAULT_HYPOTHESES, REFINED, NetworkHypotheses
from scanalign.scan import View
from scanalign.turntable import TurntableOptions

Progress = Callable[[str, int, int, str], None]
CLASSICAL = "classical: FPFH + RANSAC, ICP, pose graph"
CLASSICAL_WITH_STAGES = ("classical + scanalign stages: FPFH + RANSAC, ICP, pose graph, "
                         "turntable prior, joint refinement")
WITHOUT_JOINT = "without joint refinement"


def is_default_network(estimator: str) -> bool:
    """Whether a SequenceEvaluation's estimator name is align's default pipeline with the
    network (not an ablation of it)."""
    return estimator.startswith("network") and not estimator.endswith(WITHOUT_JOINT)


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
    trajectory_chained: of the chained odometry (None: not known, for a poses report);
    surface: the fused cloud against
    object.ply (None without it); object_size and every length in scene units;
    seconds: the time `align` took (NaN: not measured, for a poses report);
    read_seconds: reading the views from disk (NaN: not measured); times: each stage of
    `align` (None where it aligned nothing or was not run: a poses report).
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
    trajectory_chained: TrajectoryErrors | None
    drift: LoopDrift
    surface: SurfaceErrors | None
    seconds: float
    warnings: tuple[str, ...]
    read_seconds: float = math.nan
    times: StageTimes | None = None

    @property
    def seconds_with_reading(self) -> float:
        """Reading the views and aligning them (NaN where either was not measured)."""
        return self.read_seconds + self.seconds


@dataclass(frozen=True)
class AlignChoice:
    """How `eval` aligns a sequence, as `align`'s options say: methods, the network
    poses that start ICP (None: the default order; (): none, FPFH + RANSAC only); loop,
    skip_edges, turntable, joint as in AlignOptions (turntable, joint: on or off)."""

    methods: tuple[str, ...] | None = None
    loop: bool | None = None
    skip_edges: bool = False
    turntable: bool = True
    joint: bool = True

    def evaluate(self, folder: Path, weights: Path | None, seed: int, progress: Progress | None,
                 depth_scale: float, isolation: Isolation | None = None) -> SequenceEvaluation:
        """evaluate_sequence with these options (and RANSAC seeded by `seed`)."""
        options = dataclasses.replace(default_options(seed), loop=self.loop, skip_edges=self.skip_edges,
                                      turntable=TurntableOptions() if self.turntable else None,
                                      joint=JointOptions() if self.joint else None)
        if self.methods == ():
            return evaluate_sequence(folder, None, seed, options, progress, classical=True,
                                     scanalign_stages=self.turntable or self.joint,
                                     depth_scale=depth_scale, isolation=isolation)
        return evaluate_sequence(folder, weights, seed, options, progress, depth_scale=depth_scale,
                                 methods=self.methods, isolation=isolation)


def evaluate_sequence(folder: Path, weights: Path | None = None, seed: int = 0,
                      options: AlignOptions | None = None,
                      progress: Progress | None = None,
                      classical: bool = False, scanalign_stages: bool = False,
                      depth_scale: float = DEFAULT_DEPTH_SCALE,
                      methods: tuple[str, ...] | None = None,
                      isolation: Isolation | None = None) -> SequenceEvaluation:
    """Align the sequence in `folder` as `align` does (the network's hypotheses from
    `weights`, else $SCANALIGN_WEIGHTS, else the shipped weights) and measure the result.
    classical=True runs the strongest classical pipeline instead: FPFH + RANSAC for every
    pair, coarse-to-fine ICP, the pose graph with the loop edge (no network), without
    scanalign's turntable prior and joint refinement unless `scanalign_stages` (an
    ablation: what those stages do without the network). depth_scale: a recording's raw
    depth units per metre; methods: the network poses that start ICP (None: the default
    order); isolation: what of each view is kept (align's --depth-range, --remove-plane).

    Raises InputError naming the first data JSON without R, t (a recording without its
    trajectory .log), a damaged object.ply or weights that are missing;
    RegistrationError when nothing aligns.
    """
    reading = time.perf_counter()
    sequence = read_scans(Path(folder), depth_scale, isolation)
    read_seconds = time.perf_counter() - reading
    options = options or default_options(seed)
    # Checked here, where the messages can name the folder and the depth files.
    check_views(sequence.views, options.min_valid_pixels, Path(folder),
                scan_depth_files(Path(folder), sequence), (isolation or Isolation()).kept_text())
    check_sequence_ground_truth(sequence)
    # Read before the alignment: a damaged mesh is bad input, found before heavy work.
    mesh = read_mesh(sequence.mesh_path) if sequence.mesh_path is not None else None
    if classical:
        # What a user would build with Open3D has neither the turntable prior nor the
        # joint refinement: they are scanalign's own.
        if not scanalign_stages:
            options = dataclasses.replace(options, turntable=None, joint=None)
        name = _classical_name(options)
        hypotheses = _no_hypotheses
    else:
        # As align runs it: a weights file that is not there is an error, not another pipeline.
        methods = methods or DEFAULT_HYPOTHESES
        estimator, path = load_network(weights, refine=REFINED in methods)
        hypotheses = NetworkHypotheses(estimator, methods)
        name = f"network ({path})"
        if options.joint is None:
            name += f", {WITHOUT_JOINT}"
    started = time.perf_counter()
    try:
        result = align_sequence(sequence.views, options, hypotheses, progress)
    except RegistrationError as err:
        # A sequence that does not align is a measured failure, not the end of a benchmark.
        failed = failed_alignment(sequence, name, time.perf_counter() - started,
                                  sequence.notes + (str(err),))
        return dataclasses.replace(failed, read_seconds=read_seconds)
    measured = measure_alignment(sequence, result, name, seed,
                                 sequence.notes + result.warnings, mesh)
    return dataclasses.replace(measured, read_seconds=read_seconds)


def _no_hypotheses(view0: View, view1: View) -> list:
    """No network pose for any pair: each is registered by FPFH + RANSAC."""
    return []


def default_options(seed: int = 0) -> AlignOptions:
    """align's default options, FPFH + RANSAC seeded with `seed`."""
    return AlignOptions(register=RegisterOptions(global_=GlobalOptions(seed=seed)))


def _classical_name(options: AlignOptions) -> str:
    """CLASSICAL, CLASSICAL_WITH_STAGES, or the classical pipeline with the one stage on."""
    if options.turntable is not None and options.joint is not None:
        return CLASSICAL_WITH_STAGES
    stages = [name for name, stage in (("turntable prior", options.turntable),
                                       ("joint refinement", options.joint)) if stage is not None]
    return ", ".join([CLASSICAL, *stages])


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
        object_size=sequence_size(sequence.views), pairs=(),
        trajectory=nothing, trajectory_chained=nothing, drift=LoopDrift(None, None), surface=None,
        seconds=seconds, warnings=warnings)


def measure_alignment(sequence: Sequence, result: AlignResult, estimator: str, seed: int,
                      warnings: tuple[str, ...] = (),
                      mesh: tuple[np.ndarray, np.ndarray] | None = None) -> SequenceEvaluation:
    """Compare an AlignResult of `sequence` (views indexed 0..N-1) with its ground truth;
    mesh: (vertices, faces) of its object.ply, read here when not given."""
    return _measure(sequence, result.T_world_from_view, result.T_world_chained, result.pairs,
                    result.cloud.points, size=result.object_size, world=result.world,
                    loop_closed=result.loop_closed, estimator=estimator, seconds=result.times.total,
                    seed=seed, warnings=warnings, mesh=mesh,
                    times=result.times)


def evaluate_poses(folder: Path, poses_path: Path, seed: int = 0,
                   depth_scale: float = DEFAULT_DEPTH_SCALE,
                   isolation: Isolation | None = None) -> SequenceEvaluation:
    """The poses report at `poses_path` (`align --poses`, or another tool's poses in its
    format) against the ground truth of the sequence in `folder`, without aligning
    again: the figures of `evaluate_sequence` but the chained odometry's and the time,
    which a report does not hold; the mesh figures on the views fused at its poses (the
    default fusion of `align`), of what the report's alignment kept of each view (its
    provenance's --depth-range and --remove-plane; `isolation`, when given, must be those).

    Raises InputError for an unreadable report, one of another number of views, and what
    evaluate_sequence refuses.
    """
    report = read_pose_report(poses_path)
    isolation = _report_isolation(report, isolation, Path(poses_path))
    sequence = read_scans(Path(folder), depth_scale, isolation)
    check_sequence_ground_truth(sequence)
    mesh = read_mesh(sequence.mesh_path) if sequence.mesh_path is not None else None
    _check_report_fits(report, len(sequence.views), Path(poses_path), Path(folder))
    warnings = _other_scans(report, scan_depth_files(Path(folder), sequence), Path(poses_path))
    poses = report.T_world_from_view
    aligned = sorted(poses)
    cloud = fuse_views([sequence.views[k] for k in aligned], [poses[k] for k in aligned],
                       FuseOptions(), aligned)
    return _measure(sequence, poses, None, report.pairs, cloud.points,
                    size=sequence_size(sequence.views), world=report.world,
                    loop_closed=loop_is_closed(report.pairs, aligned),
                    estimator=f"poses file ({poses_path})", seconds=math.nan, seed=seed,
                    warnings=warnings, mesh=mesh)


def _other_scans(report: PoseReport, depth_files: list[Path], path: Path) -> tuple[str, ...]:
    """A warning when the report was made from other scans than `depth_files` (the
    sha256 of their pixels differ), which would measure one sequence's poses against
    another's truth; none for a report that does not record them."""
    if not report.view_sha256:
        return ()
    now = image_sha256s(depth_files)
    differ = [str(depth_files[k]) for k in range(len(depth_files))
              if k >= len(report.view_sha256) or report.view_sha256[k] != now[k]]
    if not differ:
        return ()
    return (f"{path}: made from other scans (the depth of {', '.join(differ)} differs from what it "
            "aligned): the figures compare its poses with another sequence's ground truth",)


def _report_isolation(report: PoseReport, given: Isolation | None, path: Path) -> Isolation:
    """What of the views to keep for scoring a report: what its alignment kept (its
    provenance), unless `given` says otherwise, which is refused: the object's size and
    the fused cloud would be of other points than those aligned."""
    near, far = report.depth_range or (None, None)
    recorded = Isolation(near, far, report.remove_plane)
    if given is not None and given.active and given != recorded:
        raise InputError(f"{path}: aligned with --depth-range {recorded.window_text()} and "
                         f"{'' if recorded.remove_plane else 'no '}--remove-plane; give the same "
                         "or neither")
    return recorded


def _check_report_fits(report: PoseReport, n_views: int, path: Path, folder: Path) -> None:
    """InputError unless the report is of n_views views and aligns at least one."""
    if report.n_views != n_views:
        raise InputError(f"{path}: a report of {report.n_views} views, and {folder} holds {n_views}")
    for p in report.pairs:
        if not (0 <= p.source < n_views and 0 <= p.target < n_views):
            raise InputError(f"{path}: pair {p.source}->{p.target} names a view beyond the "
                             f"{n_views} of {folder}")
    if not report.T_world_from_view:
        raise InputError(f"{path}: aligns no view")
    if not all(0 <= k < n_views for k in report.T_world_from_view):
        raise InputError(f"{path}: poses a view beyond the {n_views} of {folder}")


def _measure(sequence: Sequence, T_world_from_view: dict[int, np.ndarray],
             T_world_chained: dict[int, np.ndarray] | None, pairs: SequenceABC,
             cloud_points: np.ndarray, *, size: float, world: str, loop_closed: bool,
             estimator: str, seconds: float, seed: int, warnings: tuple[str, ...],
             mesh: tuple[np.ndarray, np.ndarray] | None,
             times: StageTimes | None = None) -> SequenceEvaluation:
    """The SequenceEvaluation of world poses (and the chained ones, None when unknown),
    pairs (PairReport or ReportedPair: source, target, kind, method, registered, pruned,
    T_target_from_source (4, 4)) and the fused cloud's (N, 3) points, against the
    sequence's ground truth."""
    views = sequence.views
    T_gt = gt_world_poses(views)
    measured = tuple(SequencePair(p.source, p.target, p.kind, p.method, p.registered, p.pruned,
                                  _relative_errors(views, p.source, p.target, p.T_target_from_source,
                                                   size))
                     for p in pairs)
    drift = LoopDrift(_drift(views, T_world_chained, size) if T_world_chained is not None else None,
                      _drift(views, T_world_from_view, size))
    surface = None
    if mesh is None and sequence.mesh_path is not None:
        mesh = read_mesh(sequence.mesh_path)
    if mesh is not None:
        A = align_worlds(T_world_from_view, T_gt)
        vertices, faces = mesh
        surface = surface_errors(apply(A, cloud_points.astype(np.float64)), vertices, faces, size, seed)
    chained = trajectory_errors(T_world_chained, T_gt, size) if T_world_chained is not None else None
    return SequenceEvaluation(
        folder=str(sequence.folder), n_views=len(views), aligned_views=tuple(sorted(T_world_from_view)),
        estimator=estimator, world=world, loop_closed=loop_closed, object_size=size, pairs=measured,
        trajectory=trajectory_errors(T_world_from_view, T_gt, size), trajectory_chained=chained,
        drift=drift, surface=surface, seconds=seconds, warnings=tuple(warnings),
        times=times)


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


