"""Register one pair of views: refine each pose hypothesis, judge, fall back to FPFH + RANSAC."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from scanalign.register.cloud import ScanCloud, object_size
from scanalign.register.global_registration import fpfh_ransac
from scanalign.register.icp import IcpResult, evaluate_pose, refine_icp
from scanalign.register.options import RegisterOptions
from scanalign.register.verdict import Verdict, is_lost, judge
from scanalign.scan import View

GLOBAL_METHOD = "fpfh"


@dataclass(frozen=True)
class PoseHypothesis:
    """A start pose for ICP.

    name: where it came from ("3step", "procrustes", "chain", "identity", ...);
    T_1_from_0: (4, 4) maps view-0 camera points to view-1 camera points;
    informative: False for a mere starting guess (identity), whose disagreement with
    the refined pose says nothing; refine: False to judge the pose as it is, without
    ICP (a pose known better than the pair's geometry can say, e.g. a turntable step on
    a rotationally symmetric object, along which ICP slides).
    """

    name: str
    T_1_from_0: np.ndarray
    informative: bool = True
    refine: bool = True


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
                  hypotheses: Sequence[PoseHypothesis],
                  options: RegisterOptions | None = None) -> PairResult:
    """T_1_from_0 of two views: ICP from the hypotheses in order until one passes its
    verdict (the first is the best-measured start; refining the others as well never
    changed the outcome on 720 pairs: 480 of training objects, 240 of the benchmark);
    FPFH + RANSAC when none passes (or none is given), keeping the best candidate."""
    options = options or RegisterOptions()
    source, target = _prepare(view0, view1)
    candidates = []
    for hypothesis in hypotheses:
        candidates.append(_refine(hypothesis, source, target, options))
        if candidates[-1].verdict.ok:
            break
    ranked = _rank(candidates)
    fallback = not ranked or (not ranked[0].verdict.ok and options.fallback)
    if fallback:
        T_global = fpfh_ransac(source, target, options.global_)
        # The last resort is refined to the end: RANSAC's coarse pose often needs ICP to
        # move it far, which would count as lost for a network start.
        ranked = _rank([*ranked, _refine(PoseHypothesis(GLOBAL_METHOD, T_global), source, target,
                                         options, stop_lost=False)])
    return PairResult(tuple(ranked), fallback)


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
    """ICP from the hypothesis (stopped after the coarse level when `stop_lost` and the
    start is informative and already lost) and its verdict."""
    T_init = np.asarray(hypothesis.T_1_from_0, dtype=np.float64)
    if hypothesis.refine:
        keep_going = None
        if hypothesis.informative and stop_lost:
            def keep_going(T):
                return not is_lost(T, T_init, source, target, options.verdict)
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
