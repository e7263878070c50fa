"""Trajectory and surface measures against hand-computed values."""

import math

import numpy as np
import open3d as o3d
import pytest

from scanalign.evaluate.sequence_metrics import align_worlds, surface_errors, trajectory_errors
from scanalign.geometry.transforms import axis_angle_to_matrix, make_transform


def ring(n=6, radius=2.0):
    """T_world_from_view of cameras on a circle, looking about anywhere."""
    poses = {}
    for k in range(n):
        a = 2 * math.pi * k / n
        R = axis_angle_to_matrix(np.array([0, 1.0, 0]), a)
        poses[k] = make_transform(R, [radius * math.cos(a), 0.3 * k, radius * math.sin(a)])
    return poses


def test_another_world_frame_gives_zero():
    gt = ring()
    A = make_transform(axis_angle_to_matrix(np.array([1.0, 2, 3]), 0.7), [5.0, -1, 2])
    est = {k: np.linalg.inv(A) @ T for k, T in gt.items()}
    assert align_worlds(est, gt) == pytest.approx(A)
    e = trajectory_errors(est, gt, size=1.0)
    assert e.rotation_rmse_deg == pytest.approx(0.0, abs=1e-4)
    assert e.translation_rmse == pytest.approx(0.0, abs=1e-9) and e.views == 6


def test_one_view_turned_ten_degrees():
    gt = ring()
    est = dict(gt)
    est[3] = gt[3] @ make_transform(axis_angle_to_matrix(np.array([0, 0, 1.0]), math.radians(10)),
                                    np.zeros(3))
    e = trajectory_errors(est, gt, size=1.0)   # centres unchanged: the worlds stay aligned
    assert e.per_view_deg[3] == pytest.approx(10.0, abs=1e-6)
    assert e.rotation_rmse_deg == pytest.approx(math.sqrt(100 / 6), abs=1e-4)
    assert e.translation_rmse == pytest.approx(0.0, abs=1e-9)


def test_two_views_anchor_at_the_first():
    gt = {0: np.eye(4), 1: make_transform(np.eye(3), [1.0, 0, 0])}
    est = {0: np.eye(4), 1: make_transform(np.eye(3), [1.5, 0, 0])}
    e = trajectory_errors(est, gt, size=2.0)
    assert e.translation_rmse == pytest.approx(math.sqrt(0.25 / 2))
    assert e.translation_rmse_pct == pytest.approx(100 * e.translation_rmse / 2)


def test_surface_distances_of_points_off_a_cube():
    mesh = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0)
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    rng = np.random.default_rng(0)
    # points 0.1 above the top face (z = 1), inside its footprint
    points = np.column_stack([rng.uniform(0.2, 0.8, (500, 2)), np.full(500, 1.1)])
    e = surface_errors(points, vertices, faces, size=2.0, samples=2000)
    assert e.median == pytest.approx(0.1, abs=1e-5) and e.p90 == pytest.approx(0.1, abs=1e-5)
    assert e.median_pct == pytest.approx(5.0, abs=1e-3)
    # the mesh-to-cloud term: the five other faces are far from the points
    assert e.chamfer > 0.1 + 0.3
