import torch

from scanalign.geometry.torch_ops import euler_to_matrix
from scanalign.net.config import PoseNetConfig
from scanalign.net.pose import OneStep, Pose, PoseHeads, TwoStep, mean_pose
from tests.net.helpers import random_pose

CONFIG = PoseNetConfig(channels=(8, 16, 16), hidden=16)


def assert_proper_rotations(R: torch.Tensor) -> None:
    eye = torch.eye(3).expand_as(R)
    assert torch.allclose(R @ R.transpose(1, 2), eye, atol=1e-5)
    assert torch.allclose(torch.det(R), torch.ones(R.shape[0]), atol=1e-5)


def randomise_last_layers(module: torch.nn.Module) -> None:
    """Undo the zero initialisation so the heads output something other than identity."""
    for m in module.modules():
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.normal_(m.weight, std=2.0)
            torch.nn.init.normal_(m.bias, std=2.0)


def maps(batch: int = 3):
    g = torch.Generator().manual_seed(0)
    return [torch.randn(batch, 3, 32, 40, generator=g) for _ in range(4)] + [
        (torch.rand(batch, 1, 32, 40, generator=g) > 0.3).float()]


class TestEulerHeads:
    def test_outputs_are_proper_rotations(self):
        torch.manual_seed(0)
        for head in (OneStep(CONFIG), TwoStep(CONFIG)):
            randomise_last_layers(head)
            n0, n1, v0, v1, mask = maps()
            pose = head(v0, v1, mask) if isinstance(head, OneStep) else head(n0, n1, v0, v1, mask)
            assert pose.R.shape == (3, 3, 3) and pose.t.shape == (3, 3)
            assert_proper_rotations(pose.R)
            assert not torch.allclose(pose.R, torch.eye(3).expand(3, 3, 3))

    def test_heads_start_at_the_identity_pose(self):
        heads = PoseHeads(CONFIG)
        estimates = heads(*maps())
        for pose in (estimates.one_step, estimates.two_step, estimates.three_step):
            assert torch.allclose(pose.R, torch.eye(3).expand(3, 3, 3))
            assert torch.allclose(pose.t, torch.zeros(3, 3))

    def test_three_step_is_two_step_then_the_correction(self):
        torch.manual_seed(1)
        heads = PoseHeads(CONFIG)
        randomise_last_layers(heads)
        n0, n1, v0, v1, mask = maps()
        est = heads(n0, n1, v0, v1, mask)
        correction = heads.correction(est.two_step.apply(v0), v1, mask)
        assert torch.allclose(est.three_step.R, correction.R @ est.two_step.R, atol=1e-6)
        assert_proper_rotations(est.three_step.R)
        # Applying the composed pose equals applying 2 Step, then the correction.
        points = v0[:, :, :2, :2]
        assert torch.allclose(est.three_step.apply(points),
                              correction.apply(est.two_step.apply(points)), atol=1e-5)

    def test_data_under_the_mask_changes_nothing(self):
        head = OneStep(CONFIG)
        randomise_last_layers(head)
        _, _, v0, v1, mask = maps()
        other = torch.where(mask > 0, v1, 100.0)
        assert torch.equal(head(v0, v1, mask).t, head(v0, other, mask).t)


class TestPose:
    def test_apply_is_R_x_plus_t(self):
        R, t = random_pose(2)
        points = torch.randn(2, 3, 4, 5)
        expected = (R @ points.flatten(2)) + t[:, :, None]
        assert torch.allclose(Pose(R, t).apply(points).flatten(2), expected, atol=1e-6)

    def test_inverse_undoes_the_pose(self):
        R, t = random_pose(3, seed=7)
        pose = Pose(R, t)
        points = torch.rand(3, 3, 4, 5)
        assert torch.allclose(pose.inverse().apply(pose.apply(points)), points, atol=1e-5)


class TestMeanPose:
    def test_mean_of_opposite_turns_is_their_middle(self):
        # Turns of +a and -a about one axis, shifted by t and -t: the mean is no turn, no shift.
        angles = torch.tensor([[0.4, 0.0, 0.0], [0.0, -0.7, 0.0]])
        R_plus, R_minus = euler_to_matrix(angles), euler_to_matrix(-angles)
        t = torch.tensor([[0.1, 0.2, 0.3], [-0.3, 0.0, 0.2]])
        mean = mean_pose(Pose(R_plus, t), Pose(R_minus, -t))
        assert torch.allclose(mean.R, torch.eye(3).expand(2, 3, 3), atol=1e-6)
        assert torch.allclose(mean.t, torch.zeros(2, 3))

    def test_mean_is_a_proper_rotation_between_the_two(self):
        (R_a, t_a), (R_b, t_b) = random_pose(4, seed=8), random_pose(4, seed=9)
        mean = mean_pose(Pose(R_a, t_a), Pose(R_b, t_b))
        assert_proper_rotations(mean.R)
        # Halfway: as far from one as from the other.
        to_a = torch.linalg.matrix_norm(mean.R - R_a)
        to_b = torch.linalg.matrix_norm(mean.R - R_b)
        assert torch.allclose(to_a, to_b, atol=1e-5)
