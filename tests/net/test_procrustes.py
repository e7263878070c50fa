import torch

from scanalign.geometry.torch_ops import warp
from scanalign.net.procrustes import (
    forward_backward_weights,
    pose_from_both_directions,
    pose_from_maps,
    robust_procrustes,
    weighted_procrustes,
)
from tests.net.helpers import random_pose


def correspondences(batch: int = 3, points: int = 200, dtype=torch.float64):
    """source (B, N, 3), target = R source + t, and the pose."""
    g = torch.Generator().manual_seed(2)
    source = (torch.rand(batch, points, 3, generator=g, dtype=dtype) - 0.5)
    R, t = random_pose(batch, seed=3, dtype=dtype)
    return source, source @ R.transpose(1, 2) + t[:, None], R, t


class TestWeightedProcrustes:
    def test_recovers_a_known_pose_from_exact_correspondences(self):
        source, target, R, t = correspondences()
        pose = weighted_procrustes(source, target, torch.rand(3, 200, dtype=torch.float64) + 0.1)
        assert torch.allclose(pose.R, R, atol=1e-9) and torch.allclose(pose.t, t, atol=1e-9)

    def test_zero_weights_exclude_outliers_exactly(self):
        source, target, R, t = correspondences(dtype=torch.float32)
        target[:, :50] += 5.0
        weights = torch.ones(3, 200)
        weights[:, :50] = 0
        pose = weighted_procrustes(source, target, weights)
        assert torch.allclose(pose.R, R, atol=1e-5) and torch.allclose(pose.t, t, atol=1e-5)

    def test_never_returns_a_reflection(self):
        source, _, _, _ = correspondences()
        mirrored = source * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
        pose = weighted_procrustes(source, mirrored, torch.ones(3, 200, dtype=torch.float64))
        assert torch.allclose(torch.det(pose.R), torch.ones(3, dtype=torch.float64))

    def test_is_differentiable(self):
        source, target, _, _ = correspondences(batch=1, points=12)
        target = target + 0.01 * torch.randn_like(target)
        weights = torch.rand(1, 12, dtype=torch.float64) + 0.5
        inputs = tuple(x.clone().requires_grad_() for x in (source, target, weights))

        def fn(s, q, w):
            pose = weighted_procrustes(s, q, w)
            return pose.R, pose.t

        assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5)
        R, t = fn(*inputs)
        (R.sum() + t.sum()).backward()
        for x in inputs:
            assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


class TestRobustProcrustes:
    def test_irls_removes_the_pull_of_gross_outliers(self):
        source, target, R, t = correspondences(dtype=torch.float32)
        target[:, :30] += torch.randn(3, 30, 3)  # 15 % gross outliers, all weighted 1
        weights = torch.ones(3, 200)
        plain = weighted_procrustes(source, target, weights)
        robust = robust_procrustes(source, target, weights, iterations=10)
        plain_error = (plain.t - t).norm(dim=1)
        robust_error = (robust.t - t).norm(dim=1)
        assert (robust_error < 0.1 * plain_error).all() and (robust_error < 1e-2).all()
        assert torch.allclose(robust.R, R, atol=1e-2)

    def test_pose_from_maps_uses_pixels_as_correspondences(self):
        R, t = random_pose(2, seed=5)
        v0 = torch.rand(2, 3, 8, 10) - 0.5
        v1 = torch.einsum("bij,bjhw->bihw", R, v0) + t[:, :, None, None]
        pose = pose_from_maps(v0, v1, torch.ones(2, 1, 8, 10))
        assert torch.allclose(pose.R, R, atol=1e-4) and torch.allclose(pose.t, t, atol=1e-4)


class TestForwardBackwardWeights:
    def test_consistent_flows_weigh_one_and_inconsistent_less(self):
        flow_01 = torch.zeros(1, 2, 16, 16)
        flow_01[:, 0] = 2.0
        weights = forward_backward_weights(flow_01, -flow_01, sigma=1.0)
        assert torch.allclose(weights[..., :-2], torch.tensor(1.0))
        assert torch.equal(weights[..., -1], torch.zeros(1, 1, 16))  # round trip leaves
        # An error of e = sigma halves the weight.
        half = forward_backward_weights(flow_01, -flow_01 + torch.tensor([1.0, 0.0]).view(
            1, 2, 1, 1), sigma=1.0)
        assert torch.allclose(half[..., :-3], torch.tensor(0.5))


def noisy_pair(seed: int = 6):
    """Vertex maps (2, 3, 12, 16) of one surface seen at the same pixels under a known
    pose, flows both ways with independent sub-pixel errors, full masks."""
    g = torch.Generator().manual_seed(seed)
    R, t = random_pose(2, seed=seed, dtype=torch.float64)
    v0 = torch.rand(2, 3, 12, 16, generator=g, dtype=torch.float64) - 0.5
    v1 = torch.einsum("bij,bjhw->bihw", R, v0) + t[:, :, None, None]
    flow_01, flow_10 = (0.6 * (torch.rand(2, 2, 12, 16, generator=g, dtype=torch.float64) - 0.5)
                        for _ in range(2))
    mask = torch.ones(2, 1, 12, 16, dtype=torch.float64)
    return v0, v1, flow_01, flow_10, mask, R, t


def both_directions(v0, v1, flow_01, flow_10, mask, sigma):
    """pose_from_both_directions on the maps warped by each flow, weighted as the network
    weights them (validity x forward-backward consistency)."""
    warped1, inside1 = warp(v1, flow_01, mask)
    warped0, inside0 = warp(v0, flow_10, mask)
    return pose_from_both_directions(
        v0, warped1, mask * inside1 * forward_backward_weights(flow_01, flow_10, sigma),
        v1, warped0, mask * inside0 * forward_backward_weights(flow_10, flow_01, sigma))


class TestPoseFromBothDirections:
    def test_recovers_a_known_pose_from_exact_correspondences(self):
        v0, v1, _, _, mask, R, t = noisy_pair()
        zero = torch.zeros(2, 2, 12, 16, dtype=torch.float64)
        pose = both_directions(v0, v1, zero, zero, mask, sigma=1.0)
        assert torch.allclose(pose.R, R, atol=1e-8) and torch.allclose(pose.t, t, atol=1e-8)

    def test_swapping_the_views_gives_the_inverse_pose(self):
        # Both flows' correspondences in one solve make the pose of (1, 0) the inverse of
        # the pose of (0, 1); the forward flow alone does not (its errors differ from
        # the backward flow's).
        v0, v1, flow_01, flow_10, mask, _, _ = noisy_pair()
        ahead = both_directions(v0, v1, flow_01, flow_10, mask, sigma=1.0)
        back = both_directions(v1, v0, flow_10, flow_01, mask, sigma=1.0)
        assert torch.allclose(back.R, ahead.R.transpose(1, 2), atol=1e-6)
        assert torch.allclose(back.t, -(ahead.R.transpose(1, 2) @ ahead.t[..., None])[..., 0],
                              atol=1e-6)
        forward_only = pose_from_maps(v1, warp(v0, flow_10)[0], mask)
        assert not torch.allclose(forward_only.R, ahead.R.transpose(1, 2), atol=1e-4)
