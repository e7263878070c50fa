import numpy as np
import pytest

from scanalign.geometry.transforms import axis_angle_to_matrix, invert, make_transform, rotation_error_deg
from scanalign.register import JointOptions, ScanCloud, refine_jointly
from tests.register.scenes import cached_turntable


def gt_world(views) -> dict[int, np.ndarray]:
    return {k: invert(make_transform(v.R, v.t)) for k, v in enumerate(views)}


def nudged(T_world_from_view: np.ndarray, angle_deg: float, axis, shift) -> np.ndarray:
    """The pose turned by `angle_deg` about `axis` through the world origin (the object's
    centre) and moved by `shift` (world frame)."""
    R = axis_angle_to_matrix(np.asarray(axis, float), np.radians(angle_deg))
    return make_transform(R, np.asarray(shift, float)) @ T_world_from_view


@pytest.fixture(scope="module")
def turntable():
    views = cached_turntable(4, 90.0, 160, 128)
    size = ScanCloud.from_view(views[0]).size
    clouds = {k: ScanCloud.from_view(v, size) for k, v in enumerate(views)}
    truth = gt_world(views)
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
    def test_pulls_every_view_back_to_the_truth(self, turntable):
        clouds, truth, start = turntable
        result = refine_jointly(clouds, start, root=0)
        before, after = errors_deg(start, truth), errors_deg(result.T_world_from_view, truth)
        assert min(before[k] for k in (1, 2, 3)) > 0.75
        for k in (1, 2, 3):
            assert after[k] < 0.5 * before[k]
        assert result.held == ()

    def test_the_root_does_not_move(self, turntable):
        clouds, truth, start = turntable
        result = refine_jointly(clouds, start, root=0)
        np.testing.assert_array_equal(result.T_world_from_view[0], start[0])
        assert result.correction_deg[0] == 0.0
        assert sorted(result.T_world_from_view) == [0, 1, 2, 3]

    def test_a_view_that_would_move_too_far_keeps_its_pose(self, turntable):
        clouds, truth, start = turntable
        result = refine_jointly(clouds, start, root=0, options=JointOptions(max_correction_deg=0.1))
        assert result.held == (1, 2, 3)
        for k in (1, 2, 3):
            np.testing.assert_array_equal(result.T_world_from_view[k], start[k])

    def test_only_the_posed_views_take_part(self, turntable):
        clouds, truth, start = turntable
        posed = {k: start[k] for k in (0, 1, 2)}
        result = refine_jointly(clouds, posed, root=0)
        assert sorted(result.T_world_from_view) == [0, 1, 2]
        assert max(errors_deg(result.T_world_from_view, truth).values()) < 0.5

    def test_a_root_without_a_pose_is_refused(self, turntable):
        clouds, _, start = turntable
        with pytest.raises(ValueError, match="root view 5"):
            refine_jointly(clouds, start, root=5)

    def test_deterministic(self, turntable):
        clouds, _, start = turntable
        a = refine_jointly(clouds, start, root=0).T_world_from_view
        b = refine_jointly(clouds, start, root=0).T_world_from_view
        # Open3D's ICP sums over threads in no fixed order: equal to the last bits only.
        for k in a:
            np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-9)
