"""Coarse-to-fine point-to-plane ICP recovers a known pose from a nearby start."""

import dataclasses

import numpy as np
import pytest

import scanalign.register.cloud as cloud_module
from scanalign.register.cloud import ScanCloud
from scanalign.register.icp import _distinct_levels, evaluate_pose, refine_icp
from scanalign.register.options import IcpOptions
from tests.register.scenes import cached_turntable, gt_T_1_from_0, perturbed, pose_errors


@pytest.fixture(scope="module")
def pair():
    view0, view1 = cached_turntable(2, 30)
    source = ScanCloud.from_view(view0)
    target = ScanCloud.from_view(view1, source.size)
    return view0, view1, source, target


class TestRefineIcp:
    def test_recovers_the_pose_from_5_degrees_off(self, pair):
        view0, view1, source, target = pair
        T_gt = gt_T_1_from_0(view0, view1)
        T_start = perturbed(T_gt, view0, 5.0, shift=0.02 * source.size)
        assert pose_errors(T_start, T_gt)[0] == pytest.approx(5.0, abs=0.01)
        result = refine_icp(source, target, T_start, IcpOptions())
        angle, shift = pose_errors(result.T_1_from_0, T_gt)
        assert angle < 0.3
        assert shift < 0.003 * source.size
        assert result.fitness > 0.8
        assert result.inlier_rmse < 0.5 * result.distance

    def test_information_is_symmetric_positive_definite(self, pair):
        view0, view1, source, target = pair
        result = refine_icp(source, target, gt_T_1_from_0(view0, view1), IcpOptions())
        info = result.information
        assert info.shape == (6, 6)
        np.testing.assert_allclose(info, info.T)
        assert np.linalg.eigvalsh(info).min() > 0
        # Open3D's information holds the number of correspondences at (5, 5).
        assert info[5, 5] == pytest.approx(result.fitness * len(source.full.points), rel=0.2)

    def test_a_dense_source_is_moved_averaged_down(self, pair, monkeypatch):
        view0, view1, _, _ = pair
        # Fresh clouds: the module's pair keeps its cached levels uncapped.
        source = ScanCloud.from_view(view0)
        target = ScanCloud.from_view(view1, source.size)
        cap = len(source.full.points) // 3
        monkeypatch.setattr(cloud_module, "MAX_SOURCE_POINTS", cap)
        T_gt = gt_T_1_from_0(view0, view1)
        result = refine_icp(source, target, perturbed(T_gt, view0, 5.0, shift=0.02 * source.size),
                            IcpOptions())
        angle, shift = pose_errors(result.T_1_from_0, T_gt)
        assert angle < 0.3 and shift < 0.003 * source.size
        # The fit is counted on the averaged source, well under the view's points.
        final_voxel = _distinct_levels(source, target, IcpOptions())[-1][0]
        moved = len(source.source_at(final_voxel).points)
        assert moved < 0.6 * len(source.full.points)
        assert result.information[5, 5] == pytest.approx(result.fitness * moved, rel=0.2)

    def test_distance_never_below_the_point_spacing(self, pair):
        _, _, source, target = pair
        result = refine_icp(source, target, np.eye(4), IcpOptions())
        assert result.distance >= 2.0 * max(source.spacing, target.spacing) - 1e-12


class TestLevels:
    def test_sparse_scans_merge_the_levels_that_pose_the_same_problem(self, pair):
        _, _, source, target = pair  # 160x128: the two finest voxels keep every point
        levels = _distinct_levels(source, target, IcpOptions())
        stages = IcpOptions().stages
        assert [iterations for _, _, iterations in levels] == [
            stages[0].iterations, stages[1].iterations + stages[2].iterations]

    def test_dense_scans_keep_every_level(self, pair):
        _, _, source, target = pair
        dense = [dataclasses.replace(c, spacing=1e-4 * c.size, _levels={}) for c in (source, target)]
        assert len(_distinct_levels(*dense, IcpOptions())) == len(IcpOptions().stages)

    def test_merged_levels_refine_as_the_levels_run_one_by_one(self, pair):
        view0, view1, source, target = pair
        T_start = perturbed(gt_T_1_from_0(view0, view1), view0, 5.0, shift=0.02 * source.size)
        merged = refine_icp(source, target, T_start, IcpOptions())
        T = T_start
        for stage in IcpOptions().stages:
            T = refine_icp(source, target, T, IcpOptions(stages=(stage,))).T_1_from_0
        angle, shift = pose_errors(merged.T_1_from_0, T)
        assert angle < 0.01 and shift < 1e-4 * source.size


class TestEvaluatePose:
    def test_judges_the_pose_as_it_is(self, pair):
        view0, view1, source, target = pair
        T_gt = gt_T_1_from_0(view0, view1)
        right = evaluate_pose(source, target, T_gt, IcpOptions())
        np.testing.assert_array_equal(right.T_1_from_0, T_gt)
        assert right.fitness > 0.8 and right.inlier_rmse < 0.5 * right.distance
        T_off = perturbed(T_gt, view0, 5.0)
        off = evaluate_pose(source, target, T_off, IcpOptions())
        np.testing.assert_array_equal(off.T_1_from_0, T_off)  # not moved towards the truth
        assert off.fitness < right.fitness - 0.1 and off.inlier_rmse > right.inlier_rmse
