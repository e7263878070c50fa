"""Flip averaging: flipped maps and conjugated poses agree, and the average over the four
flips does not change when the pair itself is flipped."""

import pytest
import torch

from scanalign.net.flips import ALL_FLIPS, flip_averaged, flip_maps, unflip_pose
from scanalign.net.pose import Pose, mean_pose
from tests.net.helpers import pair_inputs, random_pose, rotation_z
from tests.net.test_flow2pose import small_model


@pytest.mark.parametrize("flip", ALL_FLIPS)
def test_a_flipped_pair_is_moved_by_the_conjugated_pose(flip):
    inputs = pair_inputs(2, 12, 16)
    R, t = random_pose(2, seed=3)
    pose = Pose(R, t)
    vertices1 = pose.apply(inputs["vertices0"])
    # Conjugation is its own inverse: the same function maps a pose into the flipped frame.
    flipped_pose = unflip_pose(pose, flip)
    moved = flipped_pose.apply(flip_maps(inputs["vertices0"], flip))
    assert torch.allclose(moved, flip_maps(vertices1, flip), atol=1e-5)
    assert torch.allclose(torch.det(flipped_pose.R), torch.ones(2), atol=1e-5)
    back = unflip_pose(flipped_pose, flip)
    assert torch.allclose(back.R, R) and torch.allclose(back.t, t)


def test_one_channel_maps_are_only_moved():
    image = torch.arange(12.0).view(1, 1, 3, 4)
    assert torch.equal(flip_maps(image, (-1.0, 1.0, 1.0)), image.flip(3))
    assert torch.equal(flip_maps(image, (-1.0, -1.0, 1.0)), image.flip(2).flip(3))


def test_the_mean_of_two_turns_either_way_is_none():
    turn = rotation_z(20.0)
    mean = mean_pose(Pose(turn, torch.tensor([[1.0, 0.0, 0.0]])),
                     Pose(turn.transpose(1, 2), torch.tensor([[0.0, 3.0, 0.0]])))
    assert torch.allclose(mean.R, torch.eye(3)[None], atol=1e-6)
    assert torch.allclose(mean.t, torch.tensor([[0.5, 1.5, 0.0]]))


def _randomised_model():
    model = small_model()
    # Zero-initialised last layers give identity poses: poses far from it show more.
    for m in model.pose_heads.modules():
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.normal_(m.weight, std=1.0)
    return model.eval()


def test_flips_must_start_with_the_unflipped_pair():
    with pytest.raises(ValueError, match="identity"):
        flip_averaged(_randomised_model(), **pair_inputs(1, 16, 16), flips=ALL_FLIPS[1:])


def test_the_average_over_the_flips_is_the_same_for_a_flipped_pair():
    model, inputs = _randomised_model(), pair_inputs(2, 32, 40)
    averaged = flip_averaged(model, **inputs)
    with torch.no_grad():
        plain = model(**inputs, backward_flow=True)
    for flip in ALL_FLIPS[1:]:
        flipped = {name: flip_maps(x, flip) for name, x in inputs.items()}
        again = flip_averaged(model, **flipped)
        for name in ("three_step", "procrustes"):
            back = unflip_pose(getattr(again, name), flip)
            assert torch.allclose(back.R, getattr(averaged, name).R, atol=1e-4)
            assert torch.allclose(back.t, getattr(averaged, name).t, atol=1e-4)
        with torch.no_grad():
            plain_flipped = unflip_pose(model(**flipped, backward_flow=True).three_step, flip)
        # The network alone is not flip-equivariant: the test above could fail.
        assert not torch.allclose(plain_flipped.R, plain.three_step.R, atol=1e-3)
    assert torch.allclose(averaged.flow, plain.flow, atol=1e-4)  # the unflipped pass's
