import math

import torch

from scanalign.net.flow2pose import Flow2PoseOutput
from scanalign.net.losses import (
    LossTarget,
    LossWeights,
    alignment_error,
    downsample_flow,
    flow2pose_loss,
    masked_epe,
    multiscale_epe,
    rotation_error,
    translation_error,
)
from scanalign.net.pose import Pose
from tests.net.helpers import rotation_z

IDENTITY = Pose(torch.eye(3)[None], torch.zeros(1, 3))


def constant_flow(dx: float, dy: float, height: int = 8, width: int = 8) -> torch.Tensor:
    return torch.tensor([dx, dy]).view(1, 2, 1, 1).expand(1, 2, height, width).clone()


class TestEpe:
    def test_shifted_flow_has_the_shift_as_epe_and_the_mask_is_honoured(self):
        gt = torch.randn(1, 2, 8, 8)
        flow = gt + torch.tensor([3.0, 4.0]).view(1, 2, 1, 1)
        mask = torch.ones(1, 1, 8, 8)
        mask[..., :3] = 0
        flow[..., :3] = 100.0  # wrong, but masked out
        assert torch.isclose(masked_epe(flow, gt, mask), torch.tensor(5.0))

    def test_downsampling_averages_valid_pixels_and_scales_to_the_level(self):
        gt = torch.zeros(1, 2, 4, 4)
        gt[0, 0, 0, 0], gt[0, 0, 0, 1] = 4.0, 8.0
        mask = torch.zeros(1, 1, 4, 4)
        mask[0, 0, 0, :2] = 1
        flow, level_mask = downsample_flow(gt, mask, 2)
        # Mean of the two valid pixels (6 px) in pixels of the half-size grid: 3.
        assert flow[0, 0, 0, 0] == 3.0
        assert level_mask[0, 0].tolist() == [[1.0, 0.0], [0.0, 0.0]]

    def test_multiscale_weights_follow_the_stride(self):
        gt = constant_flow(8.0, 6.0, 7, 7)  # 10 px; padded to 8 x 8 by the loss
        flows = [torch.zeros(1, 2, 8 // s, 8 // s) for s in (4, 2, 1)]
        total = multiscale_epe(flows, (4, 2, 1), gt, torch.ones(1, 1, 7, 7))
        # alpha_2 10/4 + alpha_1 10/2 + alpha_0 10 with the paper's alphas.
        expected = 0.005 * 2.5 + 0.0025 * 5.0 + 0.001 * 10.0
        assert math.isclose(total.item(), expected, rel_tol=1e-6)


class TestPoseErrors:
    def test_ten_degrees_gives_ten_degrees_in_radians(self):
        R_gt = rotation_z(25.0)
        pose = Pose(rotation_z(35.0), torch.zeros(1, 3))
        assert math.isclose(rotation_error(pose, R_gt).item(), math.radians(10.0), rel_tol=1e-5)

    def test_angle_near_180_degrees_is_not_folded(self):
        pose = Pose(rotation_z(170.0), torch.zeros(1, 3))
        assert math.isclose(rotation_error(pose, torch.eye(3)[None]).item(),
                            math.radians(170.0), rel_tol=1e-5)

    def test_translation_error_is_the_distance(self):
        pose = Pose(torch.eye(3)[None], torch.tensor([[1.0, 2.0, 2.0]]))
        assert math.isclose(translation_error(pose, torch.zeros(1, 3)).item(), 3.0, rel_tol=1e-6)

    def test_alignment_error_of_a_pure_translation(self):
        v0 = torch.rand(1, 3, 6, 6)
        v1 = v0 + torch.tensor([0.3, 0.0, 0.4]).view(1, 3, 1, 1)
        mask = torch.ones(1, 1, 6, 6)
        assert math.isclose(alignment_error(IDENTITY, v0, v1, mask).item(), 0.5, rel_tol=1e-5)
        true_pose = Pose(torch.eye(3)[None], torch.tensor([[0.3, 0.0, 0.4]]))
        assert alignment_error(true_pose, v0, v1, mask).item() < 1e-6


class TestJointLoss:
    def test_terms_and_total_on_a_constructed_output(self):
        height = width = 8
        v0 = torch.rand(1, 3, height, width)
        R_gt, t_gt = rotation_z(10.0), torch.tensor([[0.1, 0.0, 0.0]])
        v1 = Pose(R_gt, t_gt).apply(v0)  # same pixels: the true flow is zero
        mask = torch.ones(1, 1, height, width)
        target = LossTarget(flow=torch.zeros(1, 2, height, width), flow_mask=mask,
                            vertices0=v0, vertices1=v1, mask1=mask, R=R_gt, t=t_gt)
        flows = [constant_flow(0.75, 1.0, 4, 4), constant_flow(1.5, 2.0)]  # 1.25 and 2.5 px
        output = Flow2PoseOutput(flow=flows[-1], flows=flows, strides=(2, 1), flow_10=None,
                                 valid=mask, one_step=IDENTITY, two_step=IDENTITY,
                                 three_step=Pose(R_gt, t_gt), procrustes=Pose(R_gt, t_gt))
        terms = flow2pose_loss(output, target, LossWeights())
        assert math.isclose(terms.epe.item(), 0.0025 * 1.25 + 0.001 * 2.5, rel_tol=1e-5)
        assert math.isclose(terms.epe_full.item(), 2.5, rel_tol=1e-5)
        ae_identity = (v1 - v0).norm(dim=1).mean().item()
        assert math.isclose(terms.ae_one_step.item(), ae_identity, rel_tol=1e-5)
        assert terms.ae_three_step.item() < 1e-6 and terms.rot_three_step.item() < 1e-4
        assert terms.trans_three_step.item() < 1e-6 and terms.ae_procrustes.item() < 1e-6
        expected = terms.epe + terms.ae_one_step + terms.ae_two_step + terms.ae_three_step \
            + terms.trans_three_step + terms.rot_three_step
        assert torch.isclose(terms.total, expected)
        assert terms.scalars()["epe_full"] == terms.epe_full.item()
