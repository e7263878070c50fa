import torch

from scanalign.net.config import InvNetConfig, PoseNetConfig
from scanalign.net.flow2pose import Flow2PoseNet
from scanalign.net.losses import LossTarget, flow2pose_loss
from tests.net.helpers import pair_inputs, random_pose

SMALL_FLOW = InvNetConfig(image_channels=(8, 8, 12, 16), normal_channels=(8, 8, 12, 16),
                          vertex_channels=(8, 8, 12, 16), max_displacement=2,
                          estimator_channels=(16, 8), upsampler_channels=8)
SMALL_POSE = PoseNetConfig(channels=(8, 16, 16), hidden=16)


def small_model(seed: int = 0) -> Flow2PoseNet:
    torch.manual_seed(seed)
    return Flow2PoseNet(SMALL_FLOW, SMALL_POSE)


def rigid_target(inputs: dict) -> LossTarget:
    """A target whose view 1 is view 0 moved by a pose, at the same pixels (zero flow)."""
    R, t = random_pose(inputs["image0"].shape[0], seed=4)
    v1 = torch.einsum("bij,bjhw->bihw", R, inputs["vertices0"]) + t[:, :, None, None]
    mask = inputs["mask0"]
    return LossTarget(flow=torch.zeros_like(inputs["image0"]).repeat(1, 2, 1, 1),
                      flow_mask=mask, vertices0=inputs["vertices0"], vertices1=v1 * mask,
                      mask1=mask, R=R, t=t)


class TestFlow2PoseNet:
    def test_outputs_have_their_shapes_and_proper_rotations(self):
        out = small_model()(**pair_inputs(2, 33, 41), backward_flow=True)
        assert out.flow.shape == out.flow_10.shape == (2, 2, 33, 41)
        assert out.valid.shape == (2, 1, 33, 41)
        for pose in (out.one_step, out.two_step, out.three_step, out.procrustes):
            assert pose.R.shape == (2, 3, 3) and pose.t.shape == (2, 3)
            assert torch.allclose(torch.det(pose.R), torch.ones(2), atol=1e-5)

    def test_with_the_backward_flow_swapping_the_views_inverts_the_rotations(self):
        # Each learned rotation is the mean of both directions' and the Procrustes pose
        # solves on both flows at once, so the pair (1, 0) gets the inverse rotation of
        # (0, 1), and from Procrustes the inverse pose. (The learned translations are a
        # plain mean in view 0's frame, which swapping changes.)
        model, inputs = small_model(), pair_inputs(2, 32, 40)
        for m in model.pose_heads.modules():  # zero-initialised last layers: identity poses
            if isinstance(m, torch.nn.Linear):
                torch.nn.init.normal_(m.weight, std=0.1)
        swapped = {name[:-1] + str(1 - int(name[-1])): x for name, x in inputs.items()}
        ahead = model(**inputs, backward_flow=True)
        back = model(**swapped, backward_flow=True)
        for name in ("one_step", "two_step", "three_step", "procrustes"):
            a, b = getattr(ahead, name), getattr(back, name).inverse()
            assert torch.allclose(a.R, b.R, atol=1e-4)
        assert torch.allclose(ahead.procrustes.t, back.procrustes.inverse().t, atol=1e-4)
        plain = model(**inputs)  # one direction: the swapped pair's pose is not the inverse
        plain_back = model(**swapped).three_step.inverse()
        assert not torch.allclose(plain.three_step.R, plain_back.R, atol=1e-3)

    def test_backward_flow_does_not_change_the_forward_flow(self):
        model, inputs = small_model(), pair_inputs(2, 32, 40)
        plain = model(**inputs).flow
        assert torch.allclose(model(**inputs, backward_flow=True).flow, plain, atol=1e-5)

    def test_detached_flow_keeps_pose_losses_out_of_inv_net(self):
        model, inputs = small_model(), pair_inputs(1, 32, 40)
        target = rigid_target(inputs)
        for m in model.pose_heads.modules():  # the zero-initialised last layers pass no
            if isinstance(m, torch.nn.Linear):  # gradient to their inputs: undo that
                torch.nn.init.normal_(m.weight, std=0.1)
        for detach in (True, False):
            model.zero_grad()
            terms = flow2pose_loss(model(**inputs, detach_flow=detach), target)
            (terms.ae_one_step + terms.ae_three_step).backward()
            flow_grads = [p.grad for p in model.flow_net.parameters() if p.grad is not None]
            reached = any(g.abs().sum() > 0 for g in flow_grads)
            assert reached is not detach

    def test_a_few_steps_reduce_the_joint_loss_on_one_pair(self):
        model, inputs = small_model(), pair_inputs(1, 32, 40)
        target = rigid_target(inputs)
        optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
        losses = []
        for _ in range(10):
            terms = flow2pose_loss(model(**inputs), target)
            optimiser.zero_grad()
            terms.total.backward()
            optimiser.step()
            losses.append(terms.total.item())
        assert losses[-1] < 0.75 * losses[0]

    def test_procrustes_recovers_the_pose_from_the_true_flow(self):
        model, inputs = small_model(), pair_inputs(1, 32, 40)
        target = rigid_target(inputs)
        for p in model.flow_net.parameters():
            torch.nn.init.zeros_(p)  # zero flow: exactly the true one here
        inputs["vertices1"], inputs["mask1"] = target.vertices1, target.mask1
        out = model(**inputs)
        assert torch.allclose(out.procrustes.R, target.R, atol=1e-4)
        assert torch.allclose(out.procrustes.t, target.t, atol=1e-4)
