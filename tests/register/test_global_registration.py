"""FPFH + RANSAC: a large rotation without a start pose, deterministically."""

import numpy as np
import pytest

from scanalign.geometry.transforms import random_rotation
from scanalign.register.global_registration import fpfh_ransac, kabsch, ransac
from scanalign.register.icp import refine_icp
from scanalign.register.options import GlobalOptions, IcpOptions
from tests.register.scenes import cloud_pair, gt_T_1_from_0, pose_errors


@pytest.fixture(scope="module")
def pair():
    return cloud_pair(60, start_deg=100)


class TestFpfhRansac:
    def test_recovers_a_60_degree_step(self, pair):
        view0, view1, source, target = pair
        T_gt = gt_T_1_from_0(view0, view1)
        T_global = fpfh_ransac(source, target, GlobalOptions())
        assert pose_errors(T_global, T_gt)[0] < 8.0
        refined = refine_icp(source, target, T_global, IcpOptions())
        assert pose_errors(refined.T_1_from_0, T_gt)[0] < 0.5

    def test_is_deterministic(self, pair):
        _, _, source, target = pair
        first = fpfh_ransac(source, target, GlobalOptions(seed=3))
        again = fpfh_ransac(source, target, GlobalOptions(seed=3))
        np.testing.assert_array_equal(first, again)


class TestRansac:
    def test_recovers_a_pose_from_mostly_wrong_matches(self):
        rng = np.random.default_rng(0)
        R = random_rotation(rng)
        src = rng.uniform(-1, 1, size=(400, 3))
        tgt = src @ R.T + [0.3, -0.2, 1.0]
        wrong = rng.random(400) < 0.8
        tgt[wrong] = rng.uniform(-1, 1, size=(wrong.sum(), 3))
        T = ransac(src, tgt, 0.02, GlobalOptions())
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-6)
        np.testing.assert_allclose(T[:3, 3], [0.3, -0.2, 1.0], atol=1e-6)

    def test_too_few_matches_give_identity(self):
        np.testing.assert_array_equal(ransac(np.zeros((2, 3)), np.ones((2, 3)), 0.1,
                                             GlobalOptions()), np.eye(4))


class TestKabsch:
    def test_exact_fit_of_a_batch(self):
        rng = np.random.default_rng(1)
        R = np.stack([random_rotation(rng) for _ in range(4)])
        t = rng.normal(size=(4, 3))
        src = rng.normal(size=(4, 6, 3))
        tgt = np.einsum("kij,knj->kni", R, src) + t[:, None]
        R_fit, t_fit = kabsch(src, tgt)
        np.testing.assert_allclose(R_fit, R, atol=1e-9)
        np.testing.assert_allclose(t_fit, t, atol=1e-9)
