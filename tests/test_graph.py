"""The chain graph: conventions, loop detection, drift correction, pruning, aligned part."""

import numpy as np
import open3d as o3d
import pytest

from scanalign.geometry.transforms import (
    axis_angle_to_matrix,
    invert,
    make_transform,
    rotation_error_deg,
)
from scanalign.graph import (
    PoseEdge,
    chain_poses,
    closes_loop,
    largest_consistent_part,
    optimise,
    view_indexed_graph,
)

AXIS = np.array([0.0, 1.0, 0.0])
SIZE = 2.0


def ring_poses(n: int, step_deg: float) -> list[np.ndarray]:
    """T_world_from_view of cameras on a ring of radius 3 looking at the origin."""
    poses = []
    for k in range(n):
        R = axis_angle_to_matrix(AXIS, np.radians(k * step_deg))
        poses.append(make_transform(R, R @ np.array([0.0, 0.0, -3.0])))
    return poses


def information() -> np.ndarray:
    """A realistic 6x6 information: 2000 points of a unit sphere 3 units away."""
    rng = np.random.default_rng(0)
    p = rng.normal(size=(2000, 3))
    p = p / np.linalg.norm(p, axis=1, keepdims=True) + [0, 0, 3]
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    return o3d.pipelines.registration.get_information_matrix_from_point_clouds(
        cloud, cloud, 0.05, np.eye(4))


def edge(poses, s, t, drift_deg=0.0, uncertain=False) -> PoseEdge:
    """Edge s -> t from ground truth, wrong by `drift_deg` about the object's vertical axis
    (through (0, 0, 3) in the target camera)."""
    T_t_from_s = invert(poses[t]) @ poses[s]
    R = axis_angle_to_matrix(AXIS, np.radians(drift_deg))
    centre = np.array([0.0, 0.0, 3.0])
    drift = make_transform(R, centre - R @ centre)
    return PoseEdge(s, t, drift @ T_t_from_s, information(), uncertain)


def max_error_deg(poses_gt, poses_est) -> float:
    return max(rotation_error_deg(poses_est[k][:3, :3], poses_gt[k][:3, :3]) for k in poses_est)


class TestChainPoses:
    def test_composes_odometry(self):
        gt = ring_poses(4, 30)
        edges = [edge(gt, k, k + 1) for k in range(3)]
        poses = chain_poses(edges, 0, gt[0])
        for k in range(4):
            np.testing.assert_allclose(poses[k], gt[k], atol=1e-9)

    def test_walks_backwards_through_a_loop_edge(self):
        gt = ring_poses(4, 90)
        edges = [edge(gt, 0, 1), edge(gt, 2, 3), edge(gt, 3, 0, uncertain=True)]
        poses = chain_poses(edges, 0, gt[0])
        assert sorted(poses) == [0, 1, 2, 3]
        np.testing.assert_allclose(poses[2], gt[2], atol=1e-9)


class TestLoopDetection:
    def steps(self, n, step):
        gt = ring_poses(n, step)
        return [edge(gt, k, k + 1).T_target_from_source for k in range(n - 1)]

    @pytest.mark.parametrize("n, step", [(8, 45), (5, 72), (4, 90), (12, 31)])
    def test_full_turn_closes(self, n, step):
        assert closes_loop(self.steps(n, step))

    @pytest.mark.parametrize("n, step", [(4, 45), (6, 30), (2, 90)])
    def test_partial_sweep_does_not(self, n, step):
        assert not closes_loop(self.steps(n, step))

    def test_back_and_forth_sweep_does_not(self):
        steps = self.steps(5, 45)
        back = [invert(T) for T in steps]
        assert not closes_loop(steps + back)

    def test_unknown_steps_count_as_the_mean(self):
        steps = self.steps(8, 45)
        steps[3] = None
        assert closes_loop(steps)
        assert not closes_loop(steps[:4])


class TestLargestPart:
    def test_picks_the_component_with_most_views(self):
        gt = ring_poses(6, 30)
        edges = [edge(gt, 0, 1), edge(gt, 2, 3), edge(gt, 3, 4), edge(gt, 4, 5)]
        assert largest_consistent_part(range(6), edges) == [2, 3, 4, 5]

    def test_single_views_when_nothing_registered(self):
        assert largest_consistent_part([0, 1, 2], []) == [0]


class TestOptimise:
    def test_three_node_loop_with_drift_is_corrected(self):
        """Pins Open3D's convention: node = T_world_from_view, edge = T_target_from_source."""
        gt = ring_poses(3, 120)
        edges = [edge(gt, 0, 1, 1.5), edge(gt, 1, 2, 1.5), edge(gt, 2, 0, uncertain=True)]
        chained = chain_poses(edges, 0, gt[0])
        result = optimise([0, 1, 2], edges, SIZE, anchors={0: gt[0]})
        assert result.pruned == ()
        np.testing.assert_allclose(result.T_world_from_view[0], gt[0], atol=1e-9)
        assert max_error_deg(gt, chained) == pytest.approx(3.0, abs=0.01)
        assert max_error_deg(gt, result.T_world_from_view) < 1.2

    def test_ring_drift_is_spread_over_the_loop(self):
        gt = ring_poses(8, 45)
        edges = [edge(gt, k, k + 1, 0.5) for k in range(7)]
        edges.append(edge(gt, 7, 0, uncertain=True))
        before = max_error_deg(gt, chain_poses(edges, 0, gt[0]))
        result = optimise(range(8), edges, SIZE, anchors={0: gt[0]})
        after = max_error_deg(gt, result.T_world_from_view)
        assert before == pytest.approx(3.5, abs=0.01)
        assert after < 0.3 * before

    def test_wrong_loop_edge_is_pruned(self):
        gt = ring_poses(8, 45)
        edges = [edge(gt, k, k + 1) for k in range(7)]
        edges.append(edge(gt, 7, 0, drift_deg=40.0, uncertain=True))
        result = optimise(range(8), edges, SIZE, anchors={0: gt[0]})
        assert result.pruned == ((7, 0),)
        assert max_error_deg(gt, result.T_world_from_view) < 0.01

    def test_keeps_only_the_largest_part(self):
        gt = ring_poses(5, 30)
        edges = [edge(gt, 0, 1), edge(gt, 2, 3), edge(gt, 3, 4)]
        result = optimise(range(5), edges, SIZE)
        assert sorted(result.T_world_from_view) == [2, 3, 4]
        np.testing.assert_allclose(result.T_world_from_view[2], np.eye(4), atol=1e-9)
        assert len(result.pose_graph.nodes) == 3


class TestViewIndexedGraph:
    def test_node_k_is_view_k_when_the_first_view_is_left_out(self):
        gt = ring_poses(5, 30)
        edges = [edge(gt, 0, 1), edge(gt, 2, 3), edge(gt, 3, 4), edge(gt, 1, 2)]
        result = optimise(range(1, 5), edges[1:], SIZE, anchors={1: gt[1]})
        assert result.views == (1, 2, 3, 4)  # the optimiser's node i is view i + 1
        exported = view_indexed_graph(result.pose_graph, result.views, 5, result.T_world_from_view)
        assert len(exported.nodes) == 5
        for k in range(1, 5):
            np.testing.assert_allclose(exported.nodes[k].pose, result.T_world_from_view[k], atol=1e-9)
        np.testing.assert_allclose(exported.nodes[0].pose, np.eye(4))
        pairs = sorted((e.source_node_id, e.target_node_id) for e in exported.edges)
        assert pairs == [(1, 2), (2, 3), (3, 4)]
        by_pair = {(e.source_node_id, e.target_node_id): e for e in exported.edges}
        np.testing.assert_allclose(by_pair[(2, 3)].transformation, edges[1].T_target_from_source)

    def test_edges_to_views_without_a_pose_are_dropped(self):
        gt = ring_poses(4, 30)
        result = optimise(range(4), [edge(gt, k, k + 1) for k in range(3)], SIZE)
        aligned = {k: result.T_world_from_view[k] for k in (0, 1, 2)}  # view 3 cut off
        exported = view_indexed_graph(result.pose_graph, result.views, 4, aligned)
        assert sorted((e.source_node_id, e.target_node_id) for e in exported.edges) == [(0, 1), (1, 2)]
        np.testing.assert_allclose(exported.nodes[3].pose, np.eye(4))
