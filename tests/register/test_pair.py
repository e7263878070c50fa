"""register_pair: hypotheses refined and ranked, FPFH + RANSAC when the best one fails;
register_first_line and finish_pair, its two halves."""

import numpy as np
import pytest

from scanalign.register import (
    AGREED_METHOD,
    GLOBAL_METHOD,
    PoseHypothesis,
    RegisterOptions,
    ScanCloud,
    finish_pair,
    identity_hypothesis,
    register_first_line,
    register_pair,
)
from tests.register.scenes import cached_turntable, gt_T_1_from_0, perturbed, pose_errors


@pytest.fixture(scope="module")
def views():
    return cached_turntable(2, 50, start_deg=40)


@pytest.fixture(scope="module")
def T_gt(views):
    return gt_T_1_from_0(*views)


class TestRegisterPair:
    def test_good_hypothesis_wins_without_fallback(self, views, T_gt):
        near = PoseHypothesis("network", perturbed(T_gt, views[0], 3.0))
        result = register_pair(*views, [near])
        assert result.method == "network"
        assert result.ok
        assert not result.fallback_used
        assert pose_errors(result.T_1_from_0, T_gt)[0] < 0.5

    def test_fallback_engages_when_the_hypothesis_is_wrong(self, views, T_gt):
        wrong = PoseHypothesis("network", perturbed(T_gt, views[0], 90.0, axis=(0, 1, 0)))
        result = register_pair(*views, [wrong])
        assert result.fallback_used
        assert result.method == GLOBAL_METHOD
        assert result.ok
        assert pose_errors(result.T_1_from_0, T_gt)[0] < 0.5
        assert [c.name for c in result.candidates] == [GLOBAL_METHOD, "network"]
        assert not result.candidates[1].verdict.ok

    def test_ranks_the_right_hypothesis_first(self, views, T_gt):
        hypotheses = [PoseHypothesis("wrong", perturbed(T_gt, views[0], 120.0, axis=(1, 0, 0))),
                      PoseHypothesis("right", perturbed(T_gt, views[0], 4.0))]
        result = register_pair(*views, hypotheses)
        assert [c.name for c in result.candidates] == ["right", "wrong"]
        assert not result.fallback_used

    def test_later_hypotheses_are_refined_only_when_the_earlier_fail(self, views, T_gt):
        right = PoseHypothesis("right", perturbed(T_gt, views[0], 3.0))
        other = PoseHypothesis("other", perturbed(T_gt, views[0], 4.0, axis=(0, 1, 0)))
        assert [c.name for c in register_pair(*views, [right, other]).candidates] == ["right"]
        wrong = PoseHypothesis("wrong", perturbed(T_gt, views[0], 90.0, axis=(0, 1, 0)))
        result = register_pair(*views, [wrong, right, other])
        assert [c.name for c in result.candidates] == ["right", "wrong"]
        assert not result.fallback_used

    def test_hypotheses_are_drawn_only_when_needed(self, views, T_gt):
        def lazy():
            yield PoseHypothesis("right", perturbed(T_gt, views[0], 3.0))
            raise AssertionError("a hypothesis after a passing one was computed")

        assert register_pair(*views, lazy()).method == "right"

    def test_a_last_resort_waits_for_global_registration(self, views, T_gt):
        def never():
            raise AssertionError("the last resort was computed though FPFH + RANSAC passed")

        result = register_pair(*views, [PoseHypothesis("refined", never, last_resort=True)])
        assert result.fallback_used and result.method == GLOBAL_METHOD and result.ok
        # When FPFH + RANSAC fails too (here: switched off), the last resort is refined.
        near = PoseHypothesis("refined", lambda: perturbed(T_gt, views[0], 3.0), last_resort=True)
        result = register_pair(*views, [near], RegisterOptions(fallback=False))
        assert result.method == "refined" and result.ok

    def test_no_hypothesis_means_global_registration(self, views, T_gt):
        result = register_pair(*views, [])
        assert result.fallback_used
        assert result.method == GLOBAL_METHOD
        assert pose_errors(result.T_1_from_0, T_gt)[0] < 0.5

    def test_fallback_can_be_switched_off(self, views, T_gt):
        wrong = PoseHypothesis("network", perturbed(T_gt, views[0], 90.0, axis=(0, 1, 0)))
        result = register_pair(*views, [wrong], RegisterOptions(fallback=False))
        assert not result.fallback_used
        assert not result.ok
        assert result.method == "network"

    def test_accepts_prepared_clouds(self, views, T_gt):
        source = ScanCloud.from_view(views[0])
        target = ScanCloud.from_view(views[1], source.size)
        result = register_pair(source, target, [identity_hypothesis()])
        assert result.ok
        assert pose_errors(result.T_1_from_0, T_gt)[0] < 0.5
        np.testing.assert_array_equal(result.best.T_init.shape, (4, 4))


class TestFirstLineThenFinish:
    def test_the_first_line_stops_before_a_last_resort_and_the_fallback(self, views, T_gt):
        drawn = []

        def hypotheses():
            drawn.append("wrong")
            yield PoseHypothesis("wrong", perturbed(T_gt, views[0], 90.0, axis=(0, 1, 0)))
            drawn.append("refined")
            yield PoseHypothesis("refined", lambda: perturbed(T_gt, views[0], 3.0), last_resort=True)

        first = register_first_line(*views, hypotheses())
        assert not first.ok and [c.name for c in first.result.candidates] == ["wrong"]
        assert not first.result.fallback_used
        # The last resort is drawn (cheap: its pose is deferred) but not refined.
        assert drawn == ["wrong", "refined"]
        result = finish_pair(first, *views)
        assert result.fallback_used and result.ok and result.method == GLOBAL_METHOD
        assert [c.name for c in result.candidates][-1] == "wrong"

    def test_a_first_line_that_passed_is_finished_as_it_is(self, views, T_gt):
        def hypotheses():
            yield PoseHypothesis("right", perturbed(T_gt, views[0], 3.0))
            raise AssertionError("a hypothesis after a passing one was drawn")

        first = register_first_line(*views, hypotheses())
        assert first.ok
        assert finish_pair(first, *views) is first.result

    def test_nothing_to_start_from_leaves_the_first_line_empty(self, views, T_gt):
        first = register_first_line(*views, [])
        assert first.result is None and not first.ok
        result = finish_pair(first, *views, RegisterOptions(fallback=False))
        assert result.fallback_used and result.method == GLOBAL_METHOD


class TestAgreedStarts:
    """Starts too far off to be believed alone (ICP moves them beyond the verdict's
    correction limit), which ICP brings to one pose."""

    @staticmethod
    def far_starts(T_gt, view, names):
        return [PoseHypothesis(names[0], perturbed(T_gt, view, 16.0)),
                PoseHypothesis(names[1], perturbed(T_gt, view, 16.0, axis=(0, 1, 0)))]

    def test_starts_of_independent_origins_that_meet_are_believed(self, views, T_gt):
        hypotheses = self.far_starts(T_gt, views[0], ("net-procrustes", "chain"))
        result = register_pair(*views, hypotheses, RegisterOptions(fallback=False))
        assert result.ok and result.method == AGREED_METHOD
        assert pose_errors(result.T_1_from_0, T_gt)[0] < 0.5
        assert not any(c.verdict.ok for c in result.candidates if c.name != AGREED_METHOD)
        assert result.best.verdict.correction_deg is None  # judged as an uninformative start
        # It starts where ICP brought the two, not from either start.
        assert pose_errors(result.best.T_init, T_gt)[0] < 1.0

    def test_one_start_under_two_names_is_no_agreement(self, views, T_gt):
        start = perturbed(T_gt, views[0], 16.0)
        hypotheses = [PoseHypothesis("net-procrustes", start), PoseHypothesis("chain", start)]
        result = register_pair(*views, hypotheses, RegisterOptions(fallback=False))
        assert not result.ok
        assert AGREED_METHOD not in [c.name for c in result.candidates]

    def test_nothing_is_agreed_once_a_start_passes(self, views, T_gt):
        # The network's start fails (ICP moves it too far); FPFH + RANSAC passes.
        result = register_pair(*views, [PoseHypothesis("net-procrustes", perturbed(T_gt, views[0], 16.0))])
        assert result.ok and result.method == GLOBAL_METHOD
        assert [c.name for c in result.candidates] == [GLOBAL_METHOD, "net-procrustes"]

    def test_the_network_poses_are_one_origin(self, views, T_gt):
        # Procrustes and 3 Step share one flow: their meeting proves nothing.
        hypotheses = self.far_starts(T_gt, views[0], ("net-procrustes", "net-3step"))
        result = register_pair(*views, hypotheses, RegisterOptions(fallback=False))
        assert not result.ok
        assert AGREED_METHOD not in [c.name for c in result.candidates]

    def test_starts_that_end_apart_do_not_agree(self, views, T_gt):
        right = PoseHypothesis("net-procrustes", perturbed(T_gt, views[0], 16.0))
        wrong = PoseHypothesis("chain", perturbed(T_gt, views[0], 120.0, axis=(1, 0, 0)))
        result = register_pair(*views, [right, wrong], RegisterOptions(fallback=False))
        assert not result.ok
        assert AGREED_METHOD not in [c.name for c in result.candidates]
