import numpy as np
import pytest

from scanalign.evaluate.sequences import gt_world_poses
from scanalign.geometry.transforms import axis_angle_to_matrix, make_transform, rotation_error_deg
from scanalign.register import JointOptions, ScanCloud, refine_jointly
from scanalign.register.joint import _neighbours
from tests.register.scenes import cached_turntable


def nudged(T_world_from_view: np.ndarray, angle_deg: float, axis, shift) -> np.ndarray:
    """The pose turned by `angle_deg` about `axis` through the world origin (the object's
    centre) and moved by `shift` (world frame)."""
    R = axis_angle_to_matrix(np.asarray(axis, float), np.radians(angle_deg))
    return make_transform(R, np.asarray(shift, float)) @ T_world_from_view


@pytest.fixture(scope="module")
def turntable():
    views = list(cached_turntable(4, 90.0, 160, 128))
    size = ScanCloud.from_view(views[0]).size
    clouds = {k: ScanCloud.from_view(v, size) for k, v in enumerate(views)}
    truth = gt_world_poses(views)
    # Each view but the root off as far as the pose graph leaves a 90-degree turntable
    # on the benchmark's worst sequence: about a degree, half a percent of the size.
    axes = [(0, 1, 0), (1, 0, 0), (0, 0, 1)]
    start = {0: truth[0]}
    for k, axis in zip((1, 2, 3), axes):
        start[k] = nudged(truth[k], 0.8, axis, 0.005 * size * np.array(axis[::-1]))
    return clouds, truth, start


def errors_deg(poses, truth) -> dict[int, float]:
    return {k: rotation_error_deg(T[:3, :3], truth[k][:3, :3]) for k, T in poses.items()}


class TestRefineJointly:
    @pytest.mark.parametrize("voxel", [JointOptions().voxel, 0.02])
    def test_pulls_every_view_back_to_the_truth(self, turntable, voxel):
        # The default voxel keeps every point at 160x128; 2 % downsamples them.
        clouds, truth, start = turntable
        result = refine_jointly(clouds, start, root=0, options=JointOptions(voxel=voxel))
        before, after = errors_deg(start, truth), errors_deg(result.T_world_from_view, truth)
        assert min(before[k] for k in (1, 2, 3)) > 0.75
        for k in (1, 2, 3):
            assert after[k] < 0.5 * before[k]
            assert result.turn_deg[k] > 0.3 and result.shift[k] > 0.001
        assert result.held == ()

    def test_the_root_does_not_move(self, turntable):
        clouds, truth, start = turntable
        result = refine_jointly(clouds, start, root=0)
        np.testing.assert_array_equal(result.T_world_from_view[0], start[0])
        assert result.turn_deg[0] == 0.0 and result.shift[0] == 0.0
        assert sorted(result.T_world_from_view) == [0, 1, 2, 3]

    @pytest.mark.parametrize("limit", [{"max_correction_deg": 0.1}, {"max_correction_shift": 0.0005}])
    def test_a_view_that_would_move_too_far_keeps_its_pose(self, turntable, limit):
        clouds, truth, start = turntable
        result = refine_jointly(clouds, start, root=0, options=JointOptions(**limit))
        assert result.held == (1, 2, 3)
        for k in (1, 2, 3):
            np.testing.assert_array_equal(result.T_world_from_view[k], start[k])

    def test_only_the_posed_views_take_part(self, turntable):
        clouds, truth, start = turntable
        posed = {k: start[k] for k in (0, 1, 2)}
        result = refine_jointly(clouds, posed, root=0)
        assert sorted(result.T_world_from_view) == [0, 1, 2]
        assert max(errors_deg(result.T_world_from_view, truth).values()) < 0.5

    def test_bad_arguments_are_refused(self, turntable):
        clouds, _, start = turntable
        with pytest.raises(ValueError, match="root view 5"):
            refine_jointly(clouds, start, root=5)
        with pytest.raises(ValueError, match=r"views \[3\] have a pose but no cloud"):
            refine_jointly({k: clouds[k] for k in (0, 1, 2)}, start, root=0)
        with pytest.raises(ValueError, match=r"view 1: .* shape \(3, 3\)"):
            refine_jointly(clouds, {**start, 1: np.eye(3)}, root=0)

    def test_deterministic(self, turntable):
        clouds, _, start = turntable
        a = refine_jointly(clouds, start, root=0).T_world_from_view
        b = refine_jointly(clouds, start, root=0).T_world_from_view
        # Open3D's ICP sums over threads in no fixed order: equal to the last bits only.
        for k in a:
            np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-9)


def test_neighbours_are_the_views_on_the_same_side(turntable):
    _, truth, _ = turntable
    # 90-degree steps: the views either side, not the one opposite.
    assert _neighbours(0, truth, 100.0) == [1, 3]
    assert _neighbours(2, truth, 100.0) == [1, 3]
    assert _neighbours(0, truth, 80.0) == []
