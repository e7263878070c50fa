"""The verdict: right poses pass, wrong ones fail for a reason that names the check."""

import dataclasses

import numpy as np
import pytest

from scanalign.geometry.transforms import invert
from scanalign.register import ScanCloud
from scanalign.register.icp import refine_icp
from scanalign.register.options import IcpOptions, VerdictOptions
from scanalign.register.verdict import (
    Verdict,
    contradicts_views,
    is_lost,
    judge,
    two_way_violation,
    visibility_violation,
)
from tests.register.scenes import cloud_pair, gt_T_1_from_0, perturbed


@pytest.fixture(scope="module")
def pair():
    return cloud_pair(45)


class TestVisibilityViolation:
    def test_right_pose_barely_violates(self, pair):
        view0, view1, source, target = pair
        T = gt_T_1_from_0(view0, view1)
        assert visibility_violation(source, target, T, 0.02 * source.size) < 0.06
        assert visibility_violation(target, source, invert(T), 0.02 * source.size) < 0.06

    @pytest.mark.parametrize("axis", [(0, 1, 0), (1, 0, 0)])
    def test_turned_round_pose_violates(self, pair, axis):
        # Turned about x, the object shows the target camera its back: points facing
        # away from it still count where they leave its silhouette.
        view0, view1, source, target = pair
        T = perturbed(gt_T_1_from_0(view0, view1), view0, 180.0, axis=axis)
        assert visibility_violation(source, target, T, 0.02 * source.size) > 0.3

    def test_depth_lost_at_grazing_angles_is_no_contradiction(self, pair):
        # A sensor that loses every surface seen beyond 60 degrees: the right pose maps
        # points of one view onto parts of the object the other has no depth for (0.27 of
        # them counted against it when every point outside the silhouette did).
        view0, view1, _, _ = pair
        source = ScanCloud.from_view(_lose_grazing(view0, 60.0))
        target = ScanCloud.from_view(_lose_grazing(view1, 60.0), source.size)
        T = gt_T_1_from_0(view0, view1)
        assert two_way_violation(source, target, T, 0.02 * source.size) < 0.5 * VerdictOptions().max_violation
        turned = perturbed(T, view0, 180.0, axis=(0, 1, 0))
        assert two_way_violation(source, target, turned, 0.02 * source.size) > VerdictOptions().max_violation


def _lose_grazing(view, limit_deg: float):
    """The view without depth where its surface is seen beyond `limit_deg` of incidence."""
    vertices = view.vertices()
    rays = vertices / np.maximum(np.linalg.norm(vertices, axis=-1, keepdims=True), 1e-12)
    seen = -np.sum(view.normals * rays, axis=-1) > np.cos(np.radians(limit_deg))
    return dataclasses.replace(view, depth=np.where(seen, view.depth, 0).astype(view.depth.dtype))


class TestStoppingAfterACoarseLevel:
    def test_a_pose_that_contradicts_the_views_is_given_up(self, pair):
        view0, view1, source, target = pair
        options, distance = VerdictOptions(), 0.02 * source.size
        T = gt_T_1_from_0(view0, view1)
        assert not contradicts_views(T, source, target, options, distance)
        turned = perturbed(T, view0, 180.0, axis=(0, 1, 0))  # the object turned round
        assert contradicts_views(turned, source, target, options, distance)
        # With the visibility check off (scans whose background is not empty) it goes on.
        assert not contradicts_views(turned, source, target, dataclasses.replace(options, max_violation=1.0),
                                     distance)

    def test_a_start_moved_far_is_lost(self, pair):
        view0, view1, source, target = pair
        T = gt_T_1_from_0(view0, view1)
        assert is_lost(T, perturbed(T, view0, 40.0), source, target, VerdictOptions())
        assert not is_lost(T, T, source, target, VerdictOptions())


class TestJudge:
    def test_right_pose_is_ok(self, pair):
        view0, view1, source, target = pair
        T_gt = gt_T_1_from_0(view0, view1)
        icp = refine_icp(source, target, T_gt, IcpOptions())
        verdict = judge(icp, T_gt, True, source, target, VerdictOptions())
        assert verdict.ok, verdict.summary
        assert verdict.summary == "ok"
        assert verdict.correction_deg < 0.5
        assert 0 < verdict.score <= 1

    def test_wrong_minimum_fails(self, pair):
        view0, view1, source, target = pair
        T_start = perturbed(gt_T_1_from_0(view0, view1), view0, 60.0, axis=(0, 0, 1))
        icp = refine_icp(source, target, T_start, IcpOptions())
        verdict = judge(icp, T_start, False, source, target, VerdictOptions())
        assert not verdict.ok
        assert "visibility" in verdict.summary or "rmse" in verdict.summary
        assert verdict.correction_deg is None

    def test_large_correction_of_an_informative_start_disagrees(self, pair):
        view0, view1, source, target = pair
        T_gt = gt_T_1_from_0(view0, view1)
        icp = refine_icp(source, target, T_gt, IcpOptions())
        T_claimed = perturbed(T_gt, view0, 20.0)
        verdict = judge(icp, T_claimed, True, source, target, VerdictOptions())
        assert not verdict.ok
        assert "ICP moved the start by 20.0 deg" in verdict.summary
        uninformed = judge(icp, T_claimed, False, source, target, VerdictOptions())
        assert uninformed.ok

    def test_no_overlap_scores_zero(self, pair):
        view0, view1, source, target = pair
        far = np.eye(4)
        far[0, 3] = 10 * source.size
        icp = refine_icp(source, target, far, IcpOptions())
        verdict = judge(icp, far, False, source, target, VerdictOptions())
        assert icp.fitness == 0
        assert not verdict.ok
        assert verdict.score == 0


def test_score_prefers_a_clean_fit_to_a_fuller_one_that_contradicts_the_views():
    """A wrong pose on a symmetric object fits more points but puts some where the other
    camera saw free space; the score must rank the consistent pose first."""
    fuller = Verdict(fitness=1.0, rmse_ratio=0.3, violation=0.1, correction_deg=None,
                     correction_shift=None, failures=())
    clean = Verdict(fitness=0.8, rmse_ratio=0.3, violation=0.0, correction_deg=None,
                    correction_shift=None, failures=())
    assert clean.score > fuller.score
