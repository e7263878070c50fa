"""A full turn that the pairs which passed do not close: their disagreeing poses are doubted."""

import numpy as np
import pytest

from scanalign.geometry.transforms import axis_angle_to_matrix, make_transform
from scanalign.pipeline import AlignOptions, _open_turn
from scanalign.register.icp import IcpResult
from scanalign.register.pair import Candidate, PairResult
from scanalign.register.verdict import Verdict
from scanalign.turntable import TurntableOptions, common_step, turns_once

UP = np.array([0.0, 1.0, 0.0])


def _passed(step_deg: float) -> PairResult:
    """A pair that passed its verdict with a turn of step_deg about the turntable axis."""
    T = make_transform(axis_angle_to_matrix(UP, np.radians(step_deg)), np.zeros(3))
    icp = IcpResult(T, 0.9, 0.01, 0.03, lambda: np.eye(6))
    return PairResult((Candidate("net-procrustes", T, icp, Verdict(0.9, 0.3, 0.0, 0.5, 0.0, ())),), False)


def _pairs(steps_deg):
    return [((k, k + 1, "odometry"), _passed(s)) for k, s in enumerate(steps_deg)]


def _step(pairs, n_views: int, options: AlignOptions):
    votes = [turns_once(r.T_1_from_0, n_views, options.turntable) for _, r in pairs]
    return common_step([r.T_1_from_0 for _, r in pairs], 1.0, options.turntable, votes)


@pytest.mark.parametrize("steps, doubted", [
    ((62.9, 71.9, 20.1, 31.0), True),   # one pair backs the 72-degree step; the chain falls short
    ((72.0, 71.5, 72.4, 71.8), False),  # the pairs close the turn
])
def test_a_turn_the_passed_pairs_do_not_close_is_doubted(steps, doubted):
    options = AlignOptions(turntable=TurntableOptions())
    pairs = _pairs(steps)
    step = _step(pairs, 5, options)
    assert step is not None and step.full_turn
    assert _open_turn(pairs, step, 5, options) is doubted


def test_no_doubt_when_the_loop_is_refused():
    options = AlignOptions(turntable=TurntableOptions(), loop=False)
    pairs = _pairs((62.9, 71.9, 20.1, 31.0))
    step = _step(pairs, 5, AlignOptions(turntable=TurntableOptions()))
    assert not _open_turn(pairs, step, 5, options)
