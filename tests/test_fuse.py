"""Fusion: aligned views merged on a voxel grid, normals oriented, colours, Poisson mesh."""

import numpy as np
import open3d as o3d
import pytest

from scanalign.fuse import (
    FuseOptions,
    MeshOptions,
    fuse_views,
    point_spacing,
    poisson_mesh,
    view_palette,
)
from scanalign.geometry.transforms import invert, make_transform
from scanalign.register.cloud import object_size
from tests.register.scenes import bumpy_blob, cached_turntable


@pytest.fixture(scope="module")
def views():
    return cached_turntable(4, 90)


@pytest.fixture(scope="module")
def poses(views):
    return [invert(make_transform(v.R, v.t)) for v in views]


@pytest.fixture(scope="module")
def fused(views, poses):
    return fuse_views(views, poses)


def distance_to_blob(points: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(bumpy_blob()))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


class TestFuseViews:
    def test_points_lie_on_the_object(self, fused):
        size = np.linalg.norm(fused.points.max(0) - fused.points.min(0))
        distance = distance_to_blob(fused.points)
        assert np.median(distance) < 0.005 * size
        assert np.percentile(distance, 95) < 0.015 * size

    def test_normals_are_unit_and_point_outwards(self, fused):
        np.testing.assert_allclose(np.linalg.norm(fused.normals, axis=1), 1.0, atol=1e-5)
        outward = np.sum(fused.normals * (fused.points - fused.points.mean(0)), axis=1) > 0
        assert outward.mean() > 0.95

    def test_default_voxel_is_the_point_spacing(self, views, fused):
        assert fused.voxel == pytest.approx(np.median([point_spacing(v) for v in views]))
        total = sum(int(v.mask.sum()) for v in views)
        assert 0.3 * total < len(fused.points) < total

    def test_default_voxel_has_a_floor_relative_to_the_size(self, views, poses, fused):
        floored = fuse_views(views, poses, FuseOptions(min_voxel=0.02))
        assert floored.voxel > fused.voxel
        assert floored.voxel == pytest.approx(0.02 * object_size(fused.points), rel=0.05)

    def test_coarser_voxel_gives_fewer_points(self, views, poses, fused):
        coarse = fuse_views(views, poses, FuseOptions(voxel=2 * fused.voxel))
        assert coarse.voxel == 2 * fused.voxel
        assert len(coarse.points) < 0.4 * len(fused.points)

    def test_intensity_colours_are_gray(self, fused):
        assert fused.colors.shape == fused.points.shape
        np.testing.assert_array_equal(fused.colors[:, 0], fused.colors[:, 2])
        assert 0 <= fused.colors.min() and fused.colors.max() <= 1

    def test_per_view_colours(self, views, poses):
        cloud = fuse_views(views, poses, FuseOptions(color_by="view"), view_ids=[3, 4, 5, 6])
        assert set(np.unique(cloud.view_ids)) == {3, 4, 5, 6}
        np.testing.assert_allclose(cloud.colors, view_palette(cloud.view_ids), atol=1e-6)

    def test_one_pose_per_view(self, views, poses):
        with pytest.raises(ValueError):
            fuse_views(views, poses[:2])

    def test_to_open3d(self, fused):
        cloud = fused.to_open3d()
        assert len(cloud.points) == len(fused.points)
        assert cloud.has_normals() and cloud.has_colors()


class TestPoissonMesh:
    def test_colours_stay_in_range(self, views, poses):
        # Saturated per-view colours: Poisson's interpolation overshoots 1 by float error.
        cloud = fuse_views(views, poses, FuseOptions(color_by="view"))
        colors = np.asarray(poisson_mesh(cloud, MeshOptions(depth=8)).vertex_colors)
        assert len(colors) > 0 and colors.min() >= 0.0 and colors.max() <= 1.0

    def test_trimmed_surface_near_the_object(self, fused):
        untrimmed = poisson_mesh(fused, MeshOptions(depth=6, max_distance=None))
        mesh = poisson_mesh(fused, MeshOptions(depth=6))
        assert len(mesh.triangles) > 500
        assert len(mesh.vertices) < len(untrimmed.vertices)
        size = np.linalg.norm(fused.points.max(0) - fused.points.min(0))
        assert np.median(distance_to_blob(np.asarray(mesh.vertices))) < 0.01 * size

    def test_trim_cuts_only_surface_far_from_the_points(self, fused):
        def from_points(mesh):  # each vertex's distance to the nearest fused point, in voxels
            vertices = o3d.geometry.PointCloud(mesh.vertices)
            return np.asarray(vertices.compute_point_cloud_distance(fused.to_open3d())) / fused.voxel

        untrimmed = poisson_mesh(fused, MeshOptions(depth=7, max_distance=None))
        mesh = poisson_mesh(fused, MeshOptions(depth=7, max_distance=3.0))
        assert from_points(untrimmed).max() > 3.0  # Poisson closed what no view saw
        assert from_points(mesh).max() <= 3.0
        # Every seen part keeps its surface: few fused points end up far from the mesh.
        surface = o3d.geometry.PointCloud(mesh.sample_points_uniformly(200_000).points)
        gaps = np.asarray(fused.to_open3d().compute_point_cloud_distance(surface)) / fused.voxel
        assert np.mean(gaps > 2.0) < 0.002
