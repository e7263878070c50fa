"""The turntable step tried early: after `_turntable_first`, a pair whose pose came from
the step does not vote for it (a pair tried from it but registered otherwise does); a
loop edge whose starts fail is registered from the step before the fallback."""

from types import SimpleNamespace

import numpy as np

from scanalign.geometry.transforms import rotation_angle_deg
from scanalign.pipeline import FIXED_STEP_METHOD, TURNTABLE_METHOD, AlignOptions, _closures, _turntable
from scanalign.register import PoseHypothesis, ScanCloud
from scanalign.register.pair import PairResult
from scanalign.turntable import CommonStep
from tests.register.scenes import cached_turntable, gt_T_1_from_0, perturbed
from tests.test_open_turn import _pairs, _passed


def _named(result: PairResult, method: str) -> PairResult:
    (best,) = result.candidates
    return PairResult((type(best)(method, best.T_init, best.icp, best.verdict),), True)


def test_only_poses_from_the_step_lose_their_vote():
    pairs = _pairs([45.0] * 6 + [45.3])
    clouds = [SimpleNamespace(size=1.0)] * 8
    options = AlignOptions()
    step_T = pairs[0][1].T_1_from_0

    untried = _turntable(clouds, pairs, options, lambda *a: None)[1]
    pairs[6] = (pairs[6][0], _named(_passed(45.3), "fpfh"))
    tried_then_fpfh = _turntable(clouds, pairs, options, lambda *a: None, {6: step_T})
    pairs[6] = (pairs[6][0], _named(_passed(45.0), FIXED_STEP_METHOD))
    tried_and_fixed = _turntable(clouds, pairs, options, lambda *a: None, {6: step_T})

    assert untried.support == 7
    assert tried_then_fpfh[1].support == 7
    assert tried_and_fixed[1].support == 6
    # Both tried pairs count as registered again from the step.
    assert tried_then_fpfh[2] == tried_and_fixed[2] == ((6, 7),)
    np.testing.assert_allclose(tried_and_fixed[1].T, step_T)


def test_a_loop_edge_that_fails_its_starts_tries_the_step_before_the_fallback():
    # A 4 x 90 turntable whose odometry chains to a wrong loop start (three 60-degree
    # poses) and whose estimator is wrong too: the step that backs the pairs repairs
    # the loop edge, and FPFH + RANSAC never runs for it.
    views = cached_turntable(4, 90)
    clouds = [ScanCloud.from_view(v) for v in views]
    pairs = _pairs([60.0] * 3)
    T_step = gt_T_1_from_0(views[0], views[1])
    step = CommonStep(T_step, support=3, spread_deg=0.0, full_turn=True)

    def wrong(v0, v1):
        return [PoseHypothesis("net", perturbed(gt_T_1_from_0(v0, v1), v0, 100.0, axis=(0, 1, 0)))]

    closures, tried = _closures(views, clouds, pairs, True, AlignOptions(), wrong,
                                lambda *a: None, step)
    (((s, t, kind), result),) = closures
    assert (s, t, kind) == (3, 0, "loop") and tried == {3: step.T}
    assert result.ok and result.method in (TURNTABLE_METHOD, FIXED_STEP_METHOD)
    assert not result.fallback_used
    assert rotation_angle_deg(result.T_1_from_0[:3, :3] @ gt_T_1_from_0(views[3], views[0])[:3, :3].T) < 1.0
    # Without a step the edge goes on to FPFH + RANSAC.
    closures, tried = _closures(views, clouds, pairs, True, AlignOptions(), wrong, lambda *a: None)
    assert tried == {} and closures[0][1].fallback_used
