"""The turntable stage's votes after `_turntable_first`: a pair whose pose came from the
step does not vote for it, a pair tried from it but registered otherwise does."""

from types import SimpleNamespace

import numpy as np

from scanalign.pipeline import FIXED_STEP_METHOD, AlignOptions, _turntable
from scanalign.register.pair import PairResult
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
