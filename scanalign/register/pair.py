"""Register one pair of views: refine each pose hypothesis, judge, fall back to FPFH + RANSAC."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np

from scanalign.register.cloud import ScanCloud, object_size
from scanalign.register.global_registration import fpfh_ransac
from scanalign.register.icp import IcpResult, evaluate_pose, refine_icp
from scanalign.register.options import RegisterOptions
from scanalign.register.verdict import Verdict, contradicts_views, correction, is_lost, judge
from scanalign.scan import View

GLOBAL_METHOD = "fpfh"
AGREED_METHOD = "agreed"
"""ICP from the pose that independent starts came to (`agreed_hypothesis`)."""


@dataclass(frozen=True)
class PoseHypothesis:
    """A start pose for ICP.

    name: where it came from ("3step", "procrustes", "chain", "identity", ...);
    T_1_from_0: (4, 4) maps view-0 camera points to view-1 camera points, or a function
    that computes it when ICP starts from it (a costly start that may never be needed);
    informative: False for a mere starting guess (identity), whose disagreement with
    the refined pose says nothing; refine: False to judge the pose as it is, without
    ICP (a pose known better than the pair's geometry can say, e.g. a turntable step on
    a rotationally symmetric object, along which ICP slides); last_resort: tried only
    after FPFH + RANSAC has failed too (the network's refined pose, which can settle on a
    symmetric object's wrong twin that passes the verdict).
    """

    name: str
    T_1_from_0: np.ndarray | Callable[[], np.ndarray]
    informative: bool = True
    refine: bool = True
    last_resort: bool = False

    def start_pose(self) -> np.ndarray:
        """The (4, 4) start pose, computed now if it was deferred."""
        pose = self.T_1_from_0() if callable(self.T_1_from_0) else self.T_1_from_0
        return np.asarray(pose, dtype=np.float64)


@dataclass(frozen=True)
class Candidate:
    """One hypothesis after ICP: its start pose, the refinement and its verdict."""

    name: str
    T_init: np.ndarray
    icp: IcpResult
    verdict: Verdict


@dataclass(frozen=True)
class PairResult:
    """The registration of view 0 (source) to view 1 (target) of a pair.

    candidates: every refined hypothesis, best first (passing verdicts before failing
    ones, then by score); fallback_used: FPFH + RANSAC was run.
    """

    candidates: tuple[Candidate, ...]
    fallback_used: bool

    @property
    def best(self) -> Candidate:
        return self.candidates[0]

    @property
    def T_1_from_0(self) -> np.ndarray:
        return self.best.icp.T_1_from_0

    @property
    def method(self) -> str:
        return self.best.name

    @property
    def ok(self) -> bool:
        return self.best.verdict.ok


def identity_hypothesis() -> PoseHypothesis:
    """The start used when nothing better is known (small steps only)."""
    return PoseHypothesis("identity", np.eye(4), informative=False)


def register_pair(view0: View | ScanCloud, view1: View | ScanCloud,
                  hypotheses: Iterable[PoseHypothesis],
                  options: RegisterOptions | None = None) -> PairResult:
    """T_1_from_0 of two views: ICP from the hypotheses in order until one passes its
    verdict (the first is the best-measured start; refining the others as well never
    changed the outcome on 720 pairs: 480 of training objects, 240 of the benchmark),
    taking each from `hypotheses` only when it is needed; FPFH + RANSAC when none passes
    (or none is given), before the first last-resort hypothesis; the best candidate wins.
    The same as `finish_pair` after `register_first_line`."""
    options = options or RegisterOptions()
    source, target = _prepare(view0, view1)
    return finish_pair(register_first_line(source, target, hypotheses, options), source, target, options)


@dataclass(frozen=True)
class FirstLine:
    """A pair after its first-line hypotheses (those before the first last resort).

    result: their candidates ranked (None when there was none); rest: the hypotheses
    not drawn yet, the last resorts among them, drawn by `finish_pair` only when needed.
    """

    result: PairResult | None
    rest: Iterator[PoseHypothesis]

    @property
    def ok(self) -> bool:
        return self.result is not None and self.result.ok


def register_first_line(view0: View | ScanCloud, view1: View | ScanCloud,
                        hypotheses: Iterable[PoseHypothesis],
                        options: RegisterOptions | None = None) -> FirstLine:
    """ICP from the hypotheses in order until one passes its verdict or a last-resort
    hypothesis comes next; neither FPFH + RANSAC nor a last resort is tried (see
    `finish_pair`), so a pair that fails here may still be repaired by cheaper means
    (the turntable step)."""
    options = options or RegisterOptions()
    source, target = _prepare(view0, view1)
    candidates: list[Candidate] = []
    drawn = iter(hypotheses)
    for hypothesis in drawn:
        if hypothesis.last_resort:
            drawn = itertools.chain([hypothesis], drawn)
            break
        candidates.append(_refine(hypothesis, source, target, options))
        if candidates[-1].verdict.ok:
            # Nothing more will be drawn: let go of the hypotheses, which may hold the
            # network's estimate (its flow at full resolution).
            drawn = iter(())
            break
    result = PairResult(tuple(_rank(candidates)), False) if candidates else None
    return FirstLine(result, drawn)


def finish_pair(first: FirstLine, view0: View | ScanCloud, view1: View | ScanCloud,
                options: RegisterOptions | None = None) -> PairResult:
    """A pair registered to the end: a first line that passed as it is; else FPFH +
    RANSAC (when the fallback is on, or nothing was tried) and the remaining hypotheses,
    the last resorts after FPFH + RANSAC; the best candidate wins. It draws from
    `first.rest`, so a FirstLine is finished once. When no candidate passes, the pose
    that two of independent origins came to starts ICP once more (`agreed_hypothesis`)."""
    options = options or RegisterOptions()
    if first.ok:
        return first.result
    source, target = _prepare(view0, view1)
    candidates = list(first.result.candidates) if first.result is not None else []
    fallback = False  # a first line never runs FPFH + RANSAC
    for hypothesis in first.rest:
        if hypothesis.last_resort and options.fallback and not fallback:
            candidates.append(_global(source, target, options))
            fallback = True
            if candidates[-1].verdict.ok:
                break
        candidates.append(_refine(hypothesis, source, target, options))
        if candidates[-1].verdict.ok:
            break
    if not fallback and (not candidates or (options.fallback and not _passed(candidates))):
        candidates.append(_global(source, target, options))
        fallback = True
    if not _passed(candidates):
        agreed = agreed_hypothesis(candidates, source, target, options)
        if agreed is not None:
            candidates.append(_refine(agreed, source, target, options))
    return PairResult(tuple(_rank(candidates)), fallback)


def _passed(candidates: Sequence[Candidate]) -> bool:
    return any(c.verdict.ok for c in candidates)


def agreed_hypothesis(candidates: Sequence[Candidate], source: ScanCloud, target: ScanCloud,
                      options: RegisterOptions) -> PoseHypothesis | None:
    """The pose that ICP brought two candidates of independent origins to (the network's
    pose and FPFH + RANSAC's, say), within options.verdict.agreement_deg and
    agreement_shift of each other, as an uninformative start; None when no two agree.

    A start that ICP moves far fails its verdict (and one moved beyond 1.5 times the
    limit is not refined past the coarse level: the poses compared may be that level's),
    since on its own it may have slid to another fit. Two starts further apart than ICP
    may move one (options.verdict.max_correction_deg, max_correction_shift) that slide to
    the same pose have found one basin instead. ICP starts once more from it, and fit,
    RMSE and visibility decide; its correction proves nothing. Only candidates that fit
    (fitness) and contradict neither view (visibility) take part: refined again, one
    that fails those would fail again. The network's poses count as one origin: they
    share one flow, and a wrong flow gives them the same wrong twin (on the benchmark's
    sensor sets, Procrustes and 3 Step agreed on a pose 144 degrees off); so do the
    turntable step's two starts. Of the agreeing pairs, the best-scoring candidate among
    them gives the pose.
    """
    verdict = options.verdict
    eligible = [c for c in candidates
                if c.verdict.fitness >= verdict.min_fitness and c.verdict.violation <= verdict.max_violation]
    best: Candidate | None = None
    for a, b in itertools.combinations(eligible, 2):
        if _origin(a.name) == _origin(b.name):
            continue
        apart, apart_shift = correction(a.T_init, b.T_init, source, target)
        if apart <= verdict.max_correction_deg and apart_shift <= verdict.max_correction_shift:
            continue
        angle, shift = correction(a.icp.T_1_from_0, b.icp.T_1_from_0, source, target)
        if angle > verdict.agreement_deg or shift > verdict.agreement_shift:
            continue
        better = max((a, b), key=lambda c: c.verdict.score)
        if best is None or better.verdict.score > best.verdict.score:
            best = better
    if best is None:
        return None
    return PoseHypothesis(AGREED_METHOD, best.icp.T_1_from_0, informative=False)


def _origin(method: str) -> str:
    """What a start pose came from: the network for all its poses (net-*), the turntable
    step for its two (pipeline's `turntable` and `turntable-fixed`), else the method."""
    if method.startswith("net-"):
        return "network"
    return "turntable" if method.startswith("turntable") else method


def _global(source: ScanCloud, target: ScanCloud, options: RegisterOptions) -> Candidate:
    """FPFH + RANSAC, refined to the end: RANSAC's coarse pose often needs ICP to move it
    far, which would count as lost for a network start."""
    T_global = fpfh_ransac(source, target, options.global_)
    return _refine(PoseHypothesis(GLOBAL_METHOD, T_global), source, target, options,
                   stop_lost=False)


def reconsider(result: PairResult, view0: View | ScanCloud, view1: View | ScanCloud,
               hypotheses: Sequence[PoseHypothesis], prefer: Callable[[np.ndarray], bool],
               options: RegisterOptions | None = None, waive: str | None = None) -> PairResult:
    """`result` with more hypotheses refined, all candidates ranked again: passing
    verdicts first, among them those whose refined pose `prefer` accepts, then those
    that pass without a waiver, then by score.
    With `waive` (the reason), the preferred candidates' soft failures are waived."""
    options = options or RegisterOptions()
    source, target = _prepare(view0, view1)
    candidates = [*result.candidates, *(_refine(h, source, target, options) for h in hypotheses)]
    if waive is not None:
        candidates = [replace(c, verdict=c.verdict.waive_soft(waive))
                      if prefer(c.icp.T_1_from_0) else c for c in candidates]
    return PairResult(tuple(_rank(candidates, prefer)), result.fallback_used)


def _prepare(view0: View | ScanCloud, view1: View | ScanCloud) -> tuple[ScanCloud, ScanCloud]:
    """ScanClouds for both, Views sharing one object size (the larger of the two)."""
    if isinstance(view0, ScanCloud) and isinstance(view1, ScanCloud):
        return view0, view1
    views = [v for v in (view0, view1) if isinstance(v, View)]
    size = max([object_size(v.points()) for v in views]
               + [c.size for c in (view0, view1) if isinstance(c, ScanCloud)])
    return tuple(v if isinstance(v, ScanCloud) else ScanCloud.from_view(v, size)
                 for v in (view0, view1))


def _refine(hypothesis: PoseHypothesis, source: ScanCloud, target: ScanCloud,
            options: RegisterOptions, stop_lost: bool = True) -> Candidate:
    """ICP from the hypothesis and its verdict. ICP stops after the coarsest level when
    the pose contradicts the views (verdict.contradicts_views), or, when `stop_lost` and
    the start is informative, after a coarse level that has moved the start too far
    (verdict.is_lost)."""
    T_init = hypothesis.start_pose()
    if hypothesis.refine:
        watch_correction = hypothesis.informative and stop_lost
        levels_done = []

        def keep_going(T, distance):
            levels_done.append(distance)
            if watch_correction and is_lost(T, T_init, source, target, options.verdict):
                return False
            # Once, after the coarsest level, where it was measured: about 10 ms at 640x480.
            return len(levels_done) > 1 or not contradicts_views(T, source, target, options.verdict,
                                                                 distance)
        icp = refine_icp(source, target, T_init, options.icp, keep_going)
    else:
        icp = evaluate_pose(source, target, T_init, options.icp)
    verdict = judge(icp, T_init, hypothesis.informative, source, target, options.verdict)
    return Candidate(hypothesis.name, T_init, icp, verdict)


def _rank(candidates: list[Candidate],
          prefer: Callable[[np.ndarray], bool] | None = None) -> list[Candidate]:
    def key(c: Candidate):
        preferred = prefer is None or prefer(c.icp.T_1_from_0)
        # A pose that passes on its own merits ranks above one whose failures were waived.
        return (not c.verdict.ok, not preferred, bool(c.verdict.waived), -c.verdict.score)

    return sorted(candidates, key=key)
