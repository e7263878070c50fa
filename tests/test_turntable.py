"""The turntable prior: the step most pairs share, its window, and full turns."""

import numpy as np
import pytest

from scanalign.geometry.transforms import axis_angle_to_matrix, make_transform, rotation_angle_deg
from scanalign.register.verdict import Verdict
from scanalign.turntable import TurntableOptions, common_step, is_full_turn, turns_once

SIZE = 2.0
UP = np.array([0.0, 1.0, 0.0])


def step(angle_deg: float, axis=UP, shift=(0.3, 0.0, 0.1)) -> np.ndarray:
    return make_transform(axis_angle_to_matrix(np.asarray(axis, float), np.radians(angle_deg)),
                          np.asarray(shift))


def test_the_majority_step_wins_over_a_wrong_pair():
    steps = [step(45.0)] * 6 + [step(45.0) @ step(100.0, axis=(1, 0, 0), shift=(0, 0, 0))]
    found = common_step(steps, SIZE)
    assert found is not None and found.support == 6
    assert rotation_angle_deg(found.T[:3, :3] @ step(45.0)[:3, :3].T) < 1e-6
    assert found.spread_deg == pytest.approx(0.0, abs=1e-6)


def test_no_step_when_the_pairs_disagree():
    assert common_step([step(a) for a in (10.0, 40.0, 80.0, 120.0)], SIZE) is None
    assert common_step([step(45.0)], SIZE) is None


def test_two_of_three_make_a_step_but_two_of_six_do_not():
    assert common_step([step(90.0), step(90.5), step(20.0)], SIZE).support == 2
    assert common_step([step(90.0), step(90.5)] + [step(a) for a in (5, 30, 60, 130)], SIZE) is None


def test_the_majority_counts_the_pairs_that_may_not_vote():
    # Two agreeing voters of two pairs make a step; of six pairs (four not voting) they do not.
    agreeing = [step(90.0), step(90.5)]
    assert common_step(agreeing, SIZE, out_of=2).support == 2
    assert common_step(agreeing, SIZE, out_of=6) is None
    assert common_step(agreeing, SIZE, turn_votes=[True, False], out_of=7) is None
    assert common_step(agreeing, SIZE, turn_votes=[True, False], out_of=6).full_turn


def test_the_full_turn_votes_for_the_step_that_completes_it():
    steps = [step(20.0, axis=(1, 0, 0)), step(90.0), step(150.0, axis=(0, 0, 1))]
    assert common_step(steps, SIZE) is None
    found = common_step(steps, SIZE, turn_votes=[False, True, False])
    assert found.support == 1 and found.full_turn
    assert rotation_angle_deg(found.T[:3, :3] @ step(90.0)[:3, :3].T) < 1e-6
    assert found.describe() == "the turntable step of 1 pair and the full turn"
    # Backed by one pair, the step repairs failed pairs but overrules no pair that passed.
    options = TurntableOptions()
    assert not found.overrules(options)
    assert common_step([step(90.0), step(90.5), step(20.0)], SIZE).overrules(options)
    # One vote is not a majority of six pairs.
    assert common_step(steps * 2, SIZE, turn_votes=[False, True, False] * 2).support == 2
    assert common_step(steps + [step(a) for a in (5, 30, 60)], SIZE,
                       turn_votes=[False, True] + [False] * 4) is None


def test_the_full_turn_breaks_no_tie_against_a_pair():
    # A lone flipped pair that turns 90 degrees about another axis: one pair and the
    # turn's vote against two pairs that agree; the two win.
    steps = [step(30.0), step(30.8), step(90.0, axis=(1, 0, 0))]
    found = common_step(steps, SIZE, turn_votes=[False, False, True])
    assert found.support == 2 and not found.full_turn
    assert rotation_angle_deg(found.T[:3, :3] @ step(30.0)[:3, :3].T) < 1.0


def test_the_full_turn_votes_for_the_whole_group():
    # The pair that turns within 5 degrees of 90 is off the centre of its group; the
    # vote goes to the group, whose medoid stays the step.
    found = common_step([step(87.0), step(87.0), step(91.0)], SIZE,
                        turn_votes=[False, False, True])
    assert found.full_turn and found.support == 3
    assert rotation_angle_deg(found.T[:3, :3] @ step(87.0)[:3, :3].T) < 1e-6


def test_a_step_turns_once_only_by_its_share_of_the_turn():
    options = TurntableOptions()
    assert turns_once(step(90.0), 4, options) and turns_once(step(93.0), 4, options)
    assert not turns_once(step(180.0), 4, options)  # four of them also come round
    assert not turns_once(step(0.0), 4, options) and not turns_once(step(72.0), 4, options)


def test_a_translation_difference_breaks_agreement():
    far = step(45.0, shift=(0.3 + 0.2 * SIZE, 0.0, 0.1))
    assert common_step([step(45.0), far, step(10.0)], SIZE) is None


def test_window_follows_the_spread_of_the_supporting_pairs():
    options = TurntableOptions()
    tight = common_step([step(45.0)] * 5, SIZE)
    assert tight.contains(step(45.5), SIZE, options) and not tight.contains(step(48.0), SIZE, options)
    loose = common_step([step(a) for a in (43.0, 44.0, 45.0, 46.0, 47.0)], SIZE)
    assert loose.spread_deg == pytest.approx(1.0, abs=1e-6)
    assert loose.contains(step(48.0), SIZE, options)


def test_full_turn():
    options = TurntableOptions()
    assert is_full_turn(common_step([step(45.0)] * 3, SIZE), 8, options)
    assert is_full_turn(common_step([step(72.0)] * 3, SIZE), 5, options)
    assert not is_full_turn(common_step([step(40.0)] * 3, SIZE), 8, options)


def test_waiving_keeps_the_hard_failures():
    verdict = Verdict(0.1, 0.7, 0.4, 20.0, 0.0, ("fitness", "rmse", "visibility", "moved"),
                      soft=("rmse", "moved"))
    waived = verdict.waive_soft("step")
    assert waived.failures == ("fitness", "visibility") and not waived.ok
    soft_only = Verdict(0.5, 0.7, 0.0, 20.0, 0.0, ("rmse",), soft=("rmse",)).waive_soft("step")
    assert soft_only.ok and soft_only.summary == "ok (step: rmse)"


def test_turn_about_the_step_axis_is_signed():
    found = common_step([step(45.0)] * 4, SIZE)
    assert found.angle_deg() == pytest.approx(45.0)
    assert found.turn_deg(step(45.0)) == pytest.approx(45.0)
    assert found.turn_deg(np.linalg.inv(step(45.0))) == pytest.approx(-45.0)
    assert found.turn_deg(step(135.0)) == pytest.approx(135.0)
    # A turn about a perpendicular axis is no turn about the turntable's, and does not
    # shrink the turn about it (the twist, not the rotation vector's projection).
    tilt = step(30.0, axis=(1, 0, 0))
    assert found.turn_deg(tilt) == pytest.approx(0.0, abs=1e-9)
    assert found.turn_deg(step(45.0) @ tilt) == pytest.approx(45.0, abs=1e-6)


def test_only_a_step_with_a_clear_axis_has_one():
    options = TurntableOptions()
    assert common_step([step(45.0)] * 4, SIZE).has_axis(options)
    assert not common_step([step(1.0)] * 4, SIZE).has_axis(options)
    assert not common_step([step(0.0)] * 4, SIZE).has_axis(options)
    assert not common_step([step(179.0)] * 4, SIZE).has_axis(options)


def test_a_pose_is_measured_against_every_whole_number_of_steps():
    found = common_step([step(45.0)] * 4, SIZE)
    assert found.is_one_step(step(45.0)) and not found.is_one_step(step(-90.0))
    assert found.whole_steps_off_deg(step(-90.0)) == pytest.approx(0.0, abs=1e-6)   # backwards
    assert found.whole_steps_off_deg(step(180.0)) == pytest.approx(0.0, abs=1e-6)
    assert found.whole_steps_off_deg(step(-20.0)) == pytest.approx(20.0, abs=1e-6)
    # A turn of a whole number of steps about another axis is no turntable's.
    assert found.whole_steps_off_deg(step(90.0, axis=(1, 0, 0))) == pytest.approx(90.0, abs=1e-6)
