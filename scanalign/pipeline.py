"""`align` as stages: prepare -> network -> pairwise (the first starts) -> turntable (the
step, for the pairs that failed) -> fallback (FPFH + RANSAC, the refined pose) ->
turntable (the recheck) -> loop closure -> pose graph -> joint refinement -> fusion ->
write. StageTimes counts the network and the fallback in `pairwise`, both turntable
steps in `turntable`, and the loop edge's own step in `loop`.

`align_sequence` is the one entry point: views in, an AlignResult out (world poses, the
report of every registered pair, the fused cloud, stage times, warnings);
`write_outputs` writes what the user asked for, each file atomically. Progress goes
through a callback `progress(stage, done, total, status)`.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np
import open3d as o3d

from scanalign import __version__
from scanalign.errors import InputError, RegistrationError
from scanalign.fuse import FusedCloud, FuseOptions, MeshOptions, fuse_views, poisson_mesh
from scanalign.geometry.transforms import invert, make_transform, rotation_angle_deg
from scanalign.graph import (
    GraphOptions,
    GraphResult,
    PoseEdge,
    chain_poses,
    closes_loop,
    connected_parts,
    optimise,
    view_indexed_graph,
)
from scanalign.io.atomic import all_or_nothing
from scanalign.io.files import image_sha256s
from scanalign.io.outputs import check_output_paths
from scanalign.io.png import write_png
from scanalign.io.pointcloud import rounded, write_mesh, write_point_cloud, write_pose_graph, write_poses
from scanalign.isolate import Isolation
from scanalign.preview import preview_image
from scanalign.register import (
    PAIR_WORKERS,
    FirstLine,
    JointOptions,
    JointResult,
    PairResult,
    PoseHypothesis,
    RegisterOptions,
    ScanCloud,
    deterministic_open3d,
    finish_pair,
    identity_hypothesis,
    map_in_threads,
    reconsider,
    refine_jointly,
    register_first_line,
    sequence_size,
)
from scanalign.scan import View
from scanalign.turntable import (
    CommonStep,
    TurntableOptions,
    common_step,
    is_full_turn,
    turns_once,
)

PoseEstimator = Callable[[View, View], Sequence[PoseHypothesis]]
Progress = Callable[[str, int, int, str], None]
EdgeKind = Literal["odometry", "loop", "skip"]
TURNTABLE_METHOD = "turntable"  # ICP started from the common turntable step
FIXED_STEP_METHOD = "turntable-fixed"  # the common step itself, not refined
CHAIN_METHOD = "chain"  # ICP started from the chained odometry (loop and skip edges)


@dataclass(frozen=True)
class AlignOptions:
    """How to align a sequence.

    loop: None = close the loop when the chained rotation comes round (about 360
    degrees), True = always register last -> first, False = never (and the turntable
    prior does not assume the views make a full turn); skip_edges: also
    register k -> k+2; strict: raise RegistrationError unless every view is aligned;
    min_valid_pixels: fewer valid depth pixels make a view unusable; gt_world: the world
    is view 0's ground-truth frame when it has R, t (else its camera frame);
    mesh: also build a Poisson mesh with these options; turntable: detect a step common
    to most pairs and register the pairs that disagree with it again from it (None: off);
    joint: after the pose graph, refine each aligned view against all its neighbours at
    once (None: off); deterministic: register on one Open3D thread, the pairs
    pair_workers at a time on threads of their own, for the same result every run
    (register/threads.py); False: on Open3D's threads, one pair at a time, faster on
    large or noisy scans, but the last bits (and where ICP slides from a wrong start,
    the result) can differ between runs.
    """

    register: RegisterOptions = field(default_factory=RegisterOptions)
    graph: GraphOptions = field(default_factory=GraphOptions)
    fuse: FuseOptions = field(default_factory=FuseOptions)
    mesh: MeshOptions | None = None
    turntable: TurntableOptions | None = field(default_factory=TurntableOptions)
    joint: JointOptions | None = field(default_factory=JointOptions)
    loop: bool | None = None
    skip_edges: bool = False
    strict: bool = False
    min_valid_pixels: int = 500
    gt_world: bool = True
    pair_workers: int = PAIR_WORKERS
    deterministic: bool = True

    @property
    def workers(self) -> int:
        """Pairs registered at a time: one on Open3D's own threads."""
        return self.pair_workers if self.deterministic else 1


@dataclass(frozen=True)
class PairReport:
    """One registered pair. T_target_from_source: (4, 4); inlier_rmse in scene units,
    rmse_relative as a fraction of the object size; step_deg: rotation of the pose;
    verdict: "ok" or the checks that failed; pruned: dropped by the pose graph."""

    source: int
    target: int
    kind: EdgeKind
    method: str
    fitness: float
    inlier_rmse: float
    rmse_relative: float
    step_deg: float
    verdict: str
    registered: bool
    fallback_used: bool
    pruned: bool
    T_target_from_source: np.ndarray


@dataclass(frozen=True)
class StageTimes:
    """Seconds spent in each stage (prepare: input checks and registration clouds)."""

    prepare: float = 0.0
    pairwise: float = 0.0
    turntable: float = 0.0
    loop: float = 0.0
    graph: float = 0.0
    joint: float = 0.0
    fuse: float = 0.0

    @property
    def total(self) -> float:
        return (self.prepare + self.pairwise + self.turntable + self.loop + self.graph
                + self.joint + self.fuse)


@dataclass(frozen=True)
class AlignResult:
    """An aligned sequence.

    T_world_from_view: view id -> (4, 4) for the aligned views (the largest consistently
    aligned part), after the pose graph and the joint refinement; T_world_chained: the
    same before the pose-graph optimisation;
    pose_graph: the optimised Open3D graph, its node i is view pose_graph_views[i]; the
    aligned views' nodes carry their final poses;
    loop_closed: a loop edge (last -> first) registered, kept by the pose graph, between
    two views of the aligned part;
    loop_correction_deg: the largest rotation the optimisation applied to a view;
    joint: what the joint refinement moved and held (None when off);
    turntable_step: the step common to most pairs, None when there is none;
    rechecked: the pairs tried from it (odometry, and the loop edge of a full turn),
    whatever then registered them;
    object_size: scene units; world: which frame the world is.
    """

    n_views: int
    T_world_from_view: dict[int, np.ndarray]
    T_world_chained: dict[int, np.ndarray]
    pairs: tuple[PairReport, ...]
    cloud: FusedCloud
    mesh: o3d.geometry.TriangleMesh | None
    pose_graph: o3d.pipelines.registration.PoseGraph
    pose_graph_views: tuple[int, ...]
    loop_closed: bool
    loop_correction_deg: float
    joint: JointResult | None
    turntable_step: CommonStep | None
    rechecked: tuple[tuple[int, int], ...]
    object_size: float
    world: str
    times: StageTimes
    warnings: tuple[str, ...]

    @property
    def aligned_views(self) -> tuple[int, ...]:
        return tuple(sorted(self.T_world_from_view))


def align_sequence(views: Sequence[View], options: AlignOptions | None = None,
                   pose_estimator: PoseEstimator | None = None,
                   progress: Progress | None = None) -> AlignResult:
    """Align a turntable (or sweep) sequence of views into one fused cloud.

    pose_estimator(view_k, view_k1) gives pose hypotheses T_k1_from_k (e.g. the
    network's, register.network.NetworkHypotheses, whose `prepare` batches the odometry
    pairs); without it ICP starts from the identity, and an estimator returning no
    hypothesis makes every pair use FPFH + RANSAC (the classical pipeline). It is called
    from options.workers threads at once, in no fixed order: it must be safe to
    call so and give the same hypotheses for the same views whatever came before.
    Raises InputError for unusable input (before any heavy work) and RegistrationError
    when nothing aligns, or with `strict` when not every view does.
    """
    options = options or AlignOptions()
    progress = progress or _no_progress
    clock = _Clock()
    # Registration on one Open3D thread, the pairs on threads of their own: the same
    # result every run (register/threads.py).
    with deterministic_open3d() if options.deterministic else contextlib.nullcontext():
        clouds = _prepare(views, options, progress)
        t_prepare = clock.lap()
        first = _odometry(views, clouds, options, pose_estimator, progress)
        t_pairwise = clock.lap()
        first, tried = _turntable_first(clouds, first, options, progress)
        t_turntable = clock.lap()
        pairs = _finish(clouds, first, options, progress)
        del first  # its unfinished hypotheses hold the network's estimates (full-resolution flow)
        t_pairwise += clock.lap()
        pairs, step, rechecked = _turntable(clouds, pairs, options, progress, tried)
        t_turntable += clock.lap()
        loop = _wants_loop(pairs, step, len(views), options)
        closures, tried_loop = _closures(views, clouds, pairs, loop, options, pose_estimator,
                                         progress, step)
        pairs += closures
        pairs, step, rechecked_loop = _loop_turntable(clouds, pairs, step, rechecked, len(views),
                                                      options, progress, tried_loop)
        rechecked += tuple(key for key in rechecked_loop if key not in rechecked)
        pairs = _off_turntable(pairs, step, options.turntable)
        t_loop = clock.lap()
        graph = _optimise(views, pairs, clouds[0].size, options, progress)
        reports = tuple(_report(key, result, clouds[0].size, key[:2] in graph.pruned)
                        for key, result in pairs)
        warnings = (_check_aligned(len(views), reports, graph, options)
                    + _order_warnings(reports, graph.T_world_from_view.keys(), step, options.turntable)
                    + _standstill_warnings(reports, graph.T_world_from_view.keys(), clouds[0].size))
        if options.loop and len(views) < 3:
            warnings += ("a loop was asked for, but 2 views have none to close: last -> first is "
                         "the pair already registered",)
        t_graph = clock.lap()
        joint = _refine(clouds, graph, options, progress)
        poses = joint.T_world_from_view if joint is not None else graph.T_world_from_view
        _write_back(graph, poses)
        warnings += _joint_warnings(joint)
        t_joint = clock.lap()
    cloud, mesh = _fuse(views, poses, options, progress)
    warnings += _coarse_voxel_warnings(cloud, clouds[0].size)
    times = StageTimes(t_prepare, t_pairwise, t_turntable, t_loop, t_graph, t_joint, clock.lap())
    return AlignResult(
        n_views=len(views), T_world_from_view=poses,
        T_world_chained=graph.T_world_chained, pairs=reports, cloud=cloud, mesh=mesh,
        pose_graph=graph.pose_graph, pose_graph_views=graph.views,
        loop_closed=loop_is_closed(reports, poses.keys()),
        loop_correction_deg=_correction(graph), joint=joint, turntable_step=step, rechecked=rechecked,
        object_size=clouds[0].size,
        world=_world_name(views, graph.root, options), times=times, warnings=warnings)


def loop_is_closed(pairs: Iterable, aligned_views: Iterable[int]) -> bool:
    """Whether a loop edge (pairs with kind, registered, pruned, source, target: a
    PairReport or a pair read back from a poses report) was registered and kept by the
    pose graph between two of the aligned views, and closes a cycle: its views are
    joined by the other kept pairs too. (A loop edge beside a broken chain only
    extends the chain: nothing checks it.)"""
    aligned = set(aligned_views)
    kept = [p for p in pairs if p.registered and not p.pruned and {p.source, p.target} <= aligned]
    return any(p.kind == "loop" and any({p.source, p.target} <= set(part) for part in
                                        connected_parts(aligned, [q for q in kept if q is not p]))
               for p in kept)


# A pair's (source, target, kind).
_Key = tuple[int, int, EdgeKind]
# A registered pair: ((source, target, kind), result).
_Pair = tuple[_Key, PairResult]
# A pair after its first-line hypotheses.
_FirstPair = tuple[_Key, FirstLine]


def _no_progress(stage: str, done: int, total: int, status: str) -> None:
    pass


class _Clock:
    """Seconds since the previous lap."""

    def __init__(self):
        self.last = time.perf_counter()

    def lap(self) -> float:
        now = time.perf_counter()
        elapsed, self.last = now - self.last, now
        return elapsed


def check_views(views: Sequence[View], min_valid_pixels: int, source: Path | None = None,
                depth_files: Sequence[Path] | None = None, kept: str = "") -> None:
    """InputError unless there are 2+ views, each with enough valid depth pixels; the
    messages name `source` (the input) and view k's depth_files[k] when given, and say
    `kept` of the pixels (which of them were kept)."""
    if len(views) < 2:
        where = f"{source}: holds" if source is not None else "got"
        raise InputError(f"{where} {len(views)} view(s); at least 2 are needed to align")
    for k, view in enumerate(views):
        valid = int(view.mask.sum())
        if valid < min_valid_pixels:
            name = depth_files[k] if depth_files is not None else f"view {k}"
            raise InputError(f"{name}: only {valid} valid depth pixels{kept}, "
                             f"at least {min_valid_pixels} are needed to register the view")


def _prepare(views: Sequence[View], options: AlignOptions, progress: Progress) -> list[ScanCloud]:
    """Check the views, then one ScanCloud each, sharing the median per-view object size."""
    check_views(views, options.min_valid_pixels)
    size = sequence_size(views)
    clouds = []
    progress("prepare", 0, len(views), "")
    for k, view in enumerate(views):
        clouds.append(ScanCloud.from_view(view, size))
        progress("prepare", k + 1, len(views), f"view {k}")
    return clouds


def _hypotheses(view0: View, view1: View, estimator: PoseEstimator | None,
                chained: PoseHypothesis | None = None) -> Iterator[PoseHypothesis]:
    """The estimator's hypotheses (after the chained one if given); identity without both.
    Drawn lazily: when the chained pose passes its verdict (a loop or skip edge of a
    good odometry), the network never runs on the pair."""
    if chained is not None:
        yield chained
    if estimator:
        yield from estimator(view0, view1)
    elif chained is None:
        yield identity_hypothesis()


def _odometry(views, clouds, options: AlignOptions, estimator, progress) -> list[_FirstPair]:
    """Every consecutive pair (k, k + 1) registered from its first-line hypotheses (see
    `register_first_line`; `_finish` does the rest). An estimator with a `prepare`
    method (the network's) gets all of them first, to batch its work."""
    pairs = []
    total = len(views) - 1
    prepare = getattr(estimator, "prepare", None)
    if prepare is not None:
        progress("network", 0, total, "")
        prepare([(views[k], views[k + 1]) for k in range(total)],
                lambda done, count: progress("network", done, count, f"{done}/{count} pairs"))
    progress("pairwise", 0, total, "")

    def first_line(k: int) -> FirstLine:
        hypotheses = _hypotheses(views[k], views[k + 1], estimator)
        return register_first_line(clouds[k], clouds[k + 1], hypotheses, options.register)

    for k, first in enumerate(map_in_threads(first_line, range(total), options.workers)):
        pairs.append(((k, k + 1, "odometry"), first))
        status = (_status(k, k + 1, first.result, "more starts") if first.result
                  else f"{k}->{k + 1} no start pose yet")
        progress("pairwise", k + 1, total, status)
    return pairs


def _turntable_first(clouds, pairs: list[_FirstPair], options: AlignOptions, progress):
    """(pairs, {pair index: the step T (4, 4) it was tried from}).

    Before a pair that failed its first-line hypotheses pays for FPFH + RANSAC and the
    last resorts, the turntable step is tried, when pairs that passed back one that may
    overrule, and they and the full turn are half of all pairs (`_turntable` explains why
    the step's pose wins). Failed poses have no vote here: two pairs given the same wrong
    start agree on its wrong step. On an 8-view 640x480 sequence two failed pairs took
    4.4 s each through the whole chain, and 1.1 s this way.
    """
    tried: dict[int, np.ndarray] = {}
    voting = [(key, first.result) for key, first in pairs if first.ok]
    if options.turntable is None or not voting:
        return pairs, tried
    step = common_step([result.T_1_from_0 for _, result in voting], clouds[0].size,
                       options.turntable, _turn_votes(voting, len(clouds), options), len(pairs))
    if step is None or not step.overrules(options.turntable):
        return pairs, tried
    redo = [i for i, (_, first) in enumerate(pairs) if first.result is not None and not first.ok]

    def from_step(i: int, key: _Key, first: FirstLine) -> FirstLine:
        return _from_step_first(first, clouds[key[0]], clouds[key[1]], step, options)

    pairs = _redo(pairs, redo, from_step, options, progress,
                  lambda key, first: _status(key[0], key[1], first.result, "the fallback"))
    tried.update((i, step.T) for i in redo)
    return pairs, tried


def _redo(pairs: list, redo: Sequence[int], work: Callable, options: AlignOptions, progress,
          status: Callable) -> list:
    """`pairs` (a list of (key, value)) with pairs[i]'s value replaced by work(i, key,
    value) for each i in `redo`, options.workers at a time on threads, the "turntable"
    stage's progress reported per pair in order with status(key, new value)."""
    pairs = list(pairs)
    if redo:
        progress("turntable", 0, len(redo), "")
    done = map_in_threads(lambda i: work(i, *pairs[i]), redo, options.workers)
    for count, (i, value) in enumerate(zip(redo, done, strict=True)):
        pairs[i] = (pairs[i][0], value)
        progress("turntable", count + 1, len(redo), status(*pairs[i]))
    return pairs


def _from_step_first(first: FirstLine, source: ScanCloud, target: ScanCloud, step: CommonStep,
                     options: AlignOptions) -> FirstLine:
    """A pair that failed its first starts, registered from the turntable step before
    `finish_pair` goes on to FPFH + RANSAC and the last resorts."""
    return FirstLine(_with_step(first.result, source, target, step, options), first.rest)


def _finish(clouds, pairs: list[_FirstPair], options: AlignOptions, progress) -> list[_Pair]:
    """The pairs that have not passed yet, registered to the end (`finish_pair`: FPFH +
    RANSAC and the last resorts)."""
    left = sum(not first.ok for _, first in pairs)
    if left:
        progress("fallback", 0, left, "")
    done, finished = [], 0

    def finish(pair: _FirstPair) -> PairResult:
        (s, t, _), first = pair
        return finish_pair(first, clouds[s], clouds[t], options.register)

    results = map_in_threads(finish, pairs, options.workers)
    for ((s, t, kind), first), result in zip(pairs, results, strict=True):
        done.append(((s, t, kind), result))
        if not first.ok:
            finished += 1
            progress("fallback", finished, left, _status(s, t, result))
    return done


def _status(source: int, target: int, result: PairResult, pending: str = "") -> str:
    """A pair's progress line; `pending`: what a pair that failed tries next (else it
    failed for good)."""
    state = "ok" if result.ok else f"failed, {pending} next" if pending else "FAILED"
    return f"{source}->{target} {result.method} fitness {result.best.icp.fitness:.2f} {state}"


def _turntable(clouds, pairs: list[_Pair], options: AlignOptions, progress,
               tried: dict[int, np.ndarray] | None = None):
    """(pairs, common step or None, rechecked pairs).

    The odometry pairs that failed, or lie outside the window of the step most of them
    share, are registered again: by ICP from the step and by the step itself. A pose
    within the window then wins, and its soft verdict failures are waived: the step is
    backed by several independent pairs, or one and the full turn, which outweighs one
    pair's fit (ICP slides along a rotationally symmetric object; a 90-degree step
    overlaps little). A pair that passed with a step of 360 / n_views degrees counts
    twice, once for the full turn it would complete: on a 4-view turntable one right
    pair then outvotes two wrong ones, and repairs the pairs that failed (it overrules
    no pair that passed: see `CommonStep.overrules`).
    tried: the pairs `_turntable_first` registered from a step (they count as rechecked);
    those whose pose came from it do not vote, and none is registered from the same step
    twice.
    """
    if options.turntable is None:
        return pairs, None, ()
    tried = tried or {}
    voters = [pair for i, pair in enumerate(pairs) if not (i in tried and _from_step(pair[1]))]
    step = common_step([result.T_1_from_0 for _, result in voters], clouds[0].size,
                       options.turntable, _turn_votes(voters, len(clouds), options))
    if step is None:  # never after `_turntable_first` found one: its voters all vote here
        return pairs, None, ()
    return _recheck(clouds, pairs, range(len(pairs)), step, options, progress,
                    _open_turn(pairs, step, len(clouds), options), tried)


def _from_step(result: PairResult) -> bool:
    """Whether the pair's pose came from a turntable step (ICP from it, or the step)."""
    return result.method in (TURNTABLE_METHOD, FIXED_STEP_METHOD)


def _open_turn(pairs: list[_Pair], step: CommonStep, n_views: int, options: AlignOptions) -> bool:
    """Whether the views make a full turn that the pairs which passed do not close: a
    pair that passed with a step of 360 / n_views degrees backs the common step, which
    comes round in n_views steps, and the chained rotation falls short of the turn.
    Then some pair that passed is wrong, and those outside the step's window are the
    ones to doubt (on a 5-view turntable two pairs passed at 20 and 25 degrees on a
    smooth object where the step is 72, and all five views were aligned 53 degrees off)."""
    return (options.loop is not False and step.full_turn
            and is_full_turn(step, n_views, options.turntable)
            and not closes_loop([result.T_1_from_0 if result.ok else None for _, result in pairs]))


def _loop_turntable(clouds, pairs: list[_Pair], step: CommonStep | None,
                    repaired: Sequence[tuple[int, int]], n_views: int, options: AlignOptions,
                    progress, tried: dict[int, np.ndarray] | None = None):
    """(pairs, common step or None, rechecked pairs) once the loop edge is registered.

    When the step makes a full turn in n_views steps, last -> first is one more step, so
    the loop edge is rechecked like the odometry pairs. Where the odometry pairs had no
    step in common, or one too weak to overrule a pair, the loop edge also counts towards
    one: on a 4-view turntable two right steps (one of them the loop) outvote two wrong
    ones that agree with nothing, and then every pair is rechecked from it.
    tried: the loop edge `_closures` registered from the step already (it counts as
    rechecked, and is not registered from the same step twice).
    """
    loop = [i for i, ((_, _, kind), _) in enumerate(pairs) if kind == "loop"]
    if options.turntable is None or not loop:
        return pairs, step, ()
    found = step
    steps = [i for i, ((_, _, kind), _) in enumerate(pairs) if kind in ("odometry", "loop")]
    if step is None or not step.overrules(options.turntable):
        # Any group large enough without the loop edge was found from the odometry alone,
        # so a step found now is one the loop edge agrees with. The pairs repaired from
        # the step found before would vote for it a second time: they do not count.
        voters = [i for i in steps if pairs[i][0][:2] not in repaired]
        recount = common_step([pairs[i][1].T_1_from_0 for i in voters], clouds[0].size,
                              options.turntable,
                              _turn_votes([pairs[i] for i in voters], n_views, options))
        if recount is not None and (step is None or recount.overrules(options.turntable)):
            step = recount
    if step is None or not is_full_turn(step, n_views, options.turntable):
        return pairs, found, ()
    return _recheck(clouds, pairs, loop if step is found else steps, step, options, progress,
                    tried=tried)


def _turn_votes(pairs: list[_Pair], n_views: int, options: AlignOptions) -> list[bool]:
    """Per pair: it passed its verdict with a step that comes round once in n_views views
    (one more vote for that step: the sequence may be a full turn, unless the loop is
    refused)."""
    return [options.loop is not False and result.ok
            and turns_once(result.T_1_from_0, n_views, options.turntable) for _, result in pairs]


def _recheck(clouds, pairs: list[_Pair], candidates: Iterable[int], step: CommonStep,
             options: AlignOptions, progress, doubted: bool = False,
             tried: dict[int, np.ndarray] | None = None):
    """(pairs, step, rechecked pairs): the candidates that failed, and those that lie
    outside the step's window when the step may overrule them (or when the pairs that
    passed are `doubted`), registered again from it; a pair `tried` from this very step
    already holds its candidates, which are only ranked again. The rechecked pairs, in
    pair order, are those and every pair `tried` before."""
    size = clouds[0].size
    overrules = step.overrules(options.turntable) or doubted
    redo = [i for i in candidates if not pairs[i][1].ok or (
        overrules and not step.contains(pairs[i][1].T_1_from_0, size, options.turntable))]

    def with_step(i: int, key: _Key, result: PairResult) -> PairResult:
        again = tried is not None and i in tried and np.array_equal(tried[i], step.T)
        return _with_step(result, clouds[key[0]], clouds[key[1]], step, options, again)

    pairs = _redo(pairs, redo, with_step, options, progress,
                  lambda key, result: _status(key[0], key[1], result))
    return pairs, step, tuple(pairs[i][0][:2] for i in sorted({*redo, *(tried or {})}))


def _with_step(result: PairResult, source: ScanCloud, target: ScanCloud, step: CommonStep,
               options: AlignOptions, started: bool = False) -> PairResult:
    """`result` reconsidered in the light of the turntable step, also started from it
    unless it was `started` from it already."""
    starts = [] if started else [PoseHypothesis(TURNTABLE_METHOD, step.T),
                                 PoseHypothesis(FIXED_STEP_METHOD, step.T, refine=False)]
    return reconsider(result, source, target, starts,
                      lambda T: step.contains(T, source.size, options.turntable),
                      options.register, waive=step.describe())


def _wants_loop(pairs: list[_Pair], step: CommonStep | None, n_views: int,
                options: AlignOptions) -> bool:
    """Forced, refused, or detected: from the chained odometry (registered pairs), or
    from the common turntable step making a full turn in n_views steps. The step sees
    the turn where one wrong pair that passed its verdict spoils the chain's sum; the
    loop edge then lets the pose graph reach the views beyond that pair."""
    if len(pairs) < 2:
        return False
    if options.loop is not None:
        return options.loop
    turntable = options.turntable
    if (step is not None and turntable is not None and turns_once(step.T, n_views, turntable)
            and is_full_turn(step, n_views, turntable)):
        return True
    return closes_loop([result.T_1_from_0 if result.ok else None for _, result in pairs])


def _closures(views, clouds, pairs, loop: bool, options: AlignOptions, estimator,
              progress, step: CommonStep | None = None):
    """(the closure pairs, {index in pairs + closures: the step T (4, 4) it was tried
    from}): the skip edges (k -> k + 2) and the loop edge (last -> first) asked for,
    each started from the chained odometry where it reaches both views. A loop edge
    whose first starts fail tries the turntable `step` before FPFH + RANSAC and the
    refined pose when the step comes round in the views and may overrule (as
    `_turntable_first` does for the odometry; `_loop_turntable` would register it from
    the step anyway)."""
    n = len(views)
    wanted: list[_Key] = []
    if options.skip_edges:
        wanted += [(k, k + 2, "skip") for k in range(n - 2)]
    if loop:
        wanted.append((n - 1, 0, "loop"))
    chained = chain_poses(_edges(pairs), 0, np.eye(4))
    closures, tried = [], {}
    early = (step is not None and options.turntable is not None and step.overrules(options.turntable)
             and is_full_turn(step, n, options.turntable))
    if wanted:
        progress("loop closure", 0, len(wanted), "")
    for i, (s, t, kind) in enumerate(wanted):
        start = None
        if s in chained and t in chained:
            start = PoseHypothesis(CHAIN_METHOD, invert(chained[t]) @ chained[s])
        hypotheses = _hypotheses(views[s], views[t], estimator, start)
        first = register_first_line(clouds[s], clouds[t], hypotheses, options.register)
        if kind == "loop" and early and first.result is not None and not first.ok:
            first = _from_step_first(first, clouds[s], clouds[t], step, options)
            tried[len(pairs) + i] = step.T
        result = finish_pair(first, clouds[s], clouds[t], options.register)
        closures.append(((s, t, kind), result))
        progress("loop closure", i + 1, len(wanted), _status(s, t, result))
    return closures, tried


def _edges(pairs: list[_Pair]) -> list[PoseEdge]:
    """Pose-graph edges of the pairs that passed their verdict; closures are uncertain."""
    return [PoseEdge(s, t, result.T_1_from_0, result.best.icp.information, kind != "odometry")
            for (s, t, kind), result in pairs if result.ok]


def _optimise(views, pairs, size: float, options: AlignOptions, progress) -> GraphResult:
    """The pose graph of the accepted edges, anchored at ground truth if asked and known."""
    edges = _edges(pairs)
    progress("pose graph", 0, 1, f"{len(edges)} edges")
    anchors = {k: invert(make_transform(v.R, v.t)) for k, v in enumerate(views)
               if options.gt_world and v.has_pose}
    graph = optimise(range(len(views)), edges, size, options.graph, anchors)
    progress("pose graph", 1, 1, f"{len(graph.pruned)} edges pruned")
    return graph


def _refine(clouds, graph: GraphResult, options: AlignOptions, progress) -> JointResult | None:
    """The graph's world poses refined jointly (None when options.joint is off)."""
    if options.joint is None:
        return None
    poses = graph.T_world_from_view
    progress("joint refinement", 0, 1, f"{len(poses)} views")
    # Pruning may leave the root on the smaller side; any kept view can hold the frame.
    root = graph.root if graph.root in poses else min(poses)
    joint = refine_jointly(dict(enumerate(clouds)), poses, root, options.joint)
    progress("joint refinement", 1, 1, f"largest turn {joint.largest_turn_deg:.2f}°")
    return joint


def _write_back(graph: GraphResult, T_world_from_view: dict[int, np.ndarray]) -> None:
    """Put the final poses into the graph's nodes, so an exported graph matches them."""
    for i, view in enumerate(graph.views):
        if view in T_world_from_view:
            graph.pose_graph.nodes[i].pose = T_world_from_view[view]


def _off_turntable(pairs: list[_Pair], step: CommonStep | None,
                   options: TurntableOptions | None) -> list[_Pair]:
    """The pairs with those odometry pairs failed that passed their verdicts but that
    no turntable makes: a pose off every whole number of common steps (forwards or
    backwards) by more than twice the steps' agreement, as views out of order and a
    wrong pose do. Only pairs that do not make one step forward are looked at, and only
    on a step with a clear axis; views out of order but registered right turn by whole
    steps, and stay (warned of by _order_warnings). A step of 20 degrees or less leaves
    no pose that far from a whole number of steps: there the rule fails nothing. Loop
    edges are left to the pose graph, which checks one against the cycle it closes (one
    standing in for a missing pair goes unchecked)."""
    if not _clear_axis(step, options):
        return pairs
    checked = []
    for key, result in pairs:
        T = result.T_1_from_0
        if key[2] == "odometry" and result.ok and not step.is_one_step(T):
            off = step.whole_steps_off_deg(T)
            if off > 2.0 * options.agree_deg:
                result = _failed(result, f"{off:.1f}° from any whole number of "
                                         f"{step.angle_deg():.1f}° turntable steps")
        checked.append((key, result))
    return checked


def _failed(result: PairResult, reason: str) -> PairResult:
    """The result with its best candidate's verdict failed for `reason`."""
    best = result.best
    verdict = replace(best.verdict, failures=best.verdict.failures + (reason,))
    return replace(result, candidates=(replace(best, verdict=verdict), *result.candidates[1:]))


def _clear_axis(step: CommonStep | None, options: TurntableOptions | None) -> bool:
    """Whether there is a common step whose axis is well defined to judge turns by."""
    return step is not None and options is not None and step.has_axis(options)


def _kept_odometry(reports: Sequence[PairReport], aligned: Iterable[int]) -> list[PairReport]:
    """The odometry pairs registered and kept by the pose graph between `aligned` views."""
    aligned = set(aligned)
    return [r for r in reports if r.kind == "odometry" and r.registered and not r.pruned
            and {r.source, r.target} <= aligned]


def _order_warnings(reports: Sequence[PairReport], aligned: Iterable[int], step: CommonStep | None,
                    options: TurntableOptions | None) -> tuple[str, ...]:
    """The kept odometry pairs between `aligned` views that do not turn by about one
    common step: backwards, or by several steps, as views out of turntable order or a
    missing view make them (none for a step without a clear axis)."""
    if not _clear_axis(step, options):
        return ()
    return tuple(f"pair {r.source}->{r.target} turns {step.turn_deg(r.T_target_from_source):.1f}° about "
                 f"the turntable axis, the common step {step.angle_deg():.1f}°: views out of order or "
                 "missing, or a wrong pose?"
                 for r in _kept_odometry(reports, aligned) if not step.is_one_step(r.T_target_from_source))


STANDSTILL_DEG = 0.1
STANDSTILL_SHIFT = 0.001
"""A kept odometry pair that turns less (degrees) and moves less (fraction of the object
size) than this did not move: the same view twice, or an object that did not turn (a
sweep of 1-degree steps turns ten times as far)."""


def _standstill_warnings(reports: Sequence[PairReport], aligned: Iterable[int],
                         size: float) -> tuple[str, ...]:
    """The kept odometry pairs between `aligned` views whose views are where each other's are."""
    still = [r for r in _kept_odometry(reports, aligned) if r.step_deg < STANDSTILL_DEG
             and np.linalg.norm(r.T_target_from_source[:3, 3]) < STANDSTILL_SHIFT * size]
    return tuple(f"pair {r.source}->{r.target} moved {r.step_deg:.2f}°: the same view twice, "
                 "or the object did not turn between them?" for r in still)


def _joint_warnings(joint: JointResult | None) -> tuple[str, ...]:
    if joint is None or not joint.held:
        return ()
    one = len(joint.held) == 1
    return (f"{_views(list(joint.held))}: the joint refinement would have moved "
            f"{'it' if one else 'them'} beyond its limits; "
            f"{'it keeps its pose-graph pose' if one else 'they keep their pose-graph poses'}",)


def _report(key: _Key, result: PairResult, size: float,
            pruned: bool) -> PairReport:
    """The report of a pair from its best candidate."""
    (source, target, kind), best = key, result.best
    return PairReport(
        source=source, target=target, kind=kind, method=result.method,
        fitness=best.icp.fitness, inlier_rmse=best.icp.inlier_rmse,
        rmse_relative=best.icp.inlier_rmse / size,
        step_deg=rotation_angle_deg(result.T_1_from_0[:3, :3]), verdict=best.verdict.summary,
        registered=result.ok, fallback_used=result.fallback_used, pruned=pruned,
        T_target_from_source=result.T_1_from_0)


def _check_aligned(n_views: int, reports, graph: GraphResult,
                   options: AlignOptions) -> tuple[str, ...]:
    """Warnings about failed pairs and left-out views; RegistrationError when nothing
    aligns, or (strict) when a view is left out."""
    warnings = [f"pair {r.source}->{r.target} ({r.kind}) not registered: {r.verdict}"
                for r in reports if not r.registered]
    warnings += [f"{r.kind} edge {r.source}->{r.target} pruned by the pose graph"
                 for r in reports if r.pruned]
    left_out = sorted(set(range(n_views)) - set(graph.T_world_from_view))
    if len(graph.T_world_from_view) < 2:
        raise RegistrationError("no pair of views could be registered; " + "; ".join(warnings))
    if left_out:
        aligned = _views(sorted(graph.T_world_from_view))
        if options.strict:
            raise RegistrationError(f"{_views(left_out)} could not be aligned (only "
                                    f"{aligned} align together); strict, so nothing is kept: "
                                    + "; ".join(warnings))
        warnings.append(f"{_views(left_out)} could not be aligned; keeping the largest "
                        f"consistently aligned part ({aligned})")
    return tuple(warnings)


def _views(ids: list[int]) -> str:
    """'view 2' or 'views 2, 3'."""
    return ("view " if len(ids) == 1 else "views ") + ", ".join(map(str, ids))


def _correction(graph: GraphResult) -> float:
    """The largest rotation (degrees) the optimisation applied to a view's pose."""
    return max(rotation_angle_deg(graph.T_world_chained[k][:3, :3].T @ T[:3, :3])
               for k, T in graph.T_world_from_view.items())


def _world_name(views: Sequence[View], root: int, options: AlignOptions) -> str:
    if options.gt_world and views[root].has_pose:
        return f"ground-truth frame of view {root}"
    return f"camera frame of view {root}"


def _fuse(views, poses: dict[int, np.ndarray], options: AlignOptions, progress):
    """The fused cloud of the aligned views, and the Poisson mesh if asked."""
    ids = sorted(poses)
    progress("fuse", 0, 1, f"{len(ids)} views")
    cloud = fuse_views([views[k] for k in ids], [poses[k] for k in ids], options.fuse, ids)
    progress("fuse", 1, 1, f"{len(cloud.points)} points")
    if options.mesh is None:
        return cloud, None
    progress("mesh", 0, 1, "Poisson reconstruction")   # seconds: a stage of its own
    mesh = poisson_mesh(cloud, options.mesh)
    progress("mesh", 1, 1, f"{len(mesh.triangles)} triangles")
    return cloud, mesh


COARSE_VOXEL = 0.05
"""A fusion voxel above this fraction of the object size blurs away the object's shape
(the automatic one is below 1 %): a sign of a --voxel in the wrong units."""


def _coarse_voxel_warnings(cloud: FusedCloud, size: float) -> tuple[str, ...]:
    if cloud.voxel <= COARSE_VOXEL * size:
        return ()
    return (f"the fusion voxel {cloud.voxel:.4g} is {cloud.voxel / size:.0%} of the object's "
            f"size ({size:.4g} scene units): the cloud keeps only {len(cloud.points)} points",)


@dataclass(frozen=True)
class AlignOutputs:
    """Where `write_outputs` puts things; None = not wanted. The mesh needs
    AlignOptions.mesh set."""

    cloud: Path
    mesh: Path | None = None
    poses: Path | None = None
    pose_graph: Path | None = None
    preview: Path | None = None

    def paths(self) -> list[Path]:
        return [Path(p) for p in (self.cloud, self.mesh, self.poses, self.pose_graph,
                                  self.preview) if p is not None]


@dataclass(frozen=True)
class Provenance:
    """What made an alignment, recorded in its poses report: the scanalign version, the
    input, each view's depth file (view k of a recording is its k-th frame), the network
    poses that started ICP (`align --pose`), the weights file and its sha256 (None for
    the classical pipeline), the weights of the refined pose's passes and their sha256
    (None where no refined pose was asked for), and the options that change the result
    (deterministic: False where registration ran on Open3D's threads, whose result can
    differ between runs; threads: align --threads, 0 for one per core, on which the
    network's last bits depend); view_sha256: the sha256 of each depth file's pixels, by
    which `eval --poses` tells a report of other scans."""

    scanalign: str
    input: str
    view_files: tuple[str, ...]
    pose: str
    weights: str | None
    weights_sha256: str | None
    loop: bool | None
    skip_edges: bool
    turntable: bool
    joint: bool
    voxel: float | None
    depth_scale: float | None
    depth_range: tuple[float | None, float | None] | None = None
    remove_plane: bool = False
    refine_weights: str | None = None
    refine_weights_sha256: str | None = None
    deterministic: bool = True
    view_sha256: tuple[str, ...] = ()
    threads: int = 0

    @classmethod
    def of(cls, scans: Path, depth_files: Sequence[Path], pose: str, weights: Path | None,
           options: AlignOptions, depth_scale: float | None,
           isolation: Isolation | None = None, refine_weights: Path | None = None,
           threads: int = 0) -> Provenance:
        """depth_scale: a recording's (None for a sequence folder); isolation: what of each
        view was kept (None: all); refine_weights: the refined pose's (None: not asked for);
        threads: --threads as given."""
        from scanalign.net.weights import weights_sha256  # torch: only when asked

        def named(path: Path | None) -> tuple[str | None, str | None]:
            return (str(path), weights_sha256(path)) if path else (None, None)

        return cls(__version__, str(scans), tuple(str(Path(f).relative_to(scans)) for f in depth_files),
                   pose, *named(weights), options.loop, options.skip_edges,
                   options.turntable is not None, options.joint is not None, options.fuse.voxel,
                   depth_scale, isolation.window if isolation else None,
                   bool(isolation and isolation.remove_plane), *named(refine_weights),
                   options.deterministic, image_sha256s(depth_files), threads)


def check_outputs(outputs: AlignOutputs, inputs: Sequence[Path] = ()) -> None:
    """InputError (before any heavy work) for an output whose folder is missing or not
    writable, that would overwrite an input file, or that is named twice."""
    check_output_paths(outputs.paths(), inputs)


def write_outputs(result: AlignResult, views: Sequence[View], outputs: AlignOutputs,
                  provenance: Provenance | None = None) -> None:
    """Write the cloud and whatever else `outputs` names: all of them or none (an
    OutputError naming the file that could not be written, e.g. on a full disk); the
    preview is rendered before anything is written. provenance: what made the result,
    recorded in the poses report."""
    if outputs.mesh is not None and result.mesh is None:
        raise ValueError("a mesh output needs AlignOptions.mesh")
    preview = render_preview(result, views) if outputs.preview is not None else None
    with all_or_nothing():
        write_point_cloud(outputs.cloud, result.cloud.to_open3d())
        if outputs.mesh is not None:
            write_mesh(outputs.mesh, result.mesh)
        if outputs.poses is not None:
            write_poses(outputs.poses, result.n_views, result.T_world_from_view, result.pairs,
                        result.world, provenance)
        if outputs.pose_graph is not None:
            write_pose_graph(outputs.pose_graph, view_indexed_graph(
                result.pose_graph, result.pose_graph_views, result.n_views, result.T_world_from_view))
        if preview is not None:
            write_png(outputs.preview, preview)


def render_preview(result: AlignResult, views: Sequence[View]) -> np.ndarray:
    """(H, W, 3) uint8: the aligned views, before (all at the root's pose, uncorrected)
    and after alignment."""
    # The poses as poses.json holds them: the last digits vary from run to run (ICP's
    # threads) and would move a pixel's shade.
    after = {k: rounded(T) for k, T in result.T_world_from_view.items()}
    root = min(after)
    before = {k: after[root] for k in range(result.n_views)}
    return preview_image(views, before, after)
