import numpy as np

from scanalign.geometry.camera import normal_map, project, range_from_zdepth, vertex_map
from tests.conftest import intrinsics, sphere_range


def test_vertex_map_of_fronto_parallel_plane_has_constant_z():
    K = intrinsics(40, 30)
    zdepth = np.full((30, 40), 2.5, np.float32)
    depth = range_from_zdepth(zdepth, K)
    vertices = vertex_map(depth, K)
    assert np.allclose(vertices[..., 2], 2.5, atol=1e-5)
    # Pixel (x, y) = (10, 5): X = (x - cx) z / f.
    assert np.isclose(vertices[5, 10, 0], (10 - K[0, 2]) * 2.5 / K[0, 0], atol=1e-5)
    assert np.isclose(vertices[5, 10, 1], (5 - K[1, 2]) * 2.5 / K[1, 1], atol=1e-5)
    # Range is larger than z off the optical axis.
    assert depth[0, 0] > 2.5


def test_vertices_project_back_to_their_pixels():
    K = intrinsics(40, 30)
    depth = np.full((30, 40), 3.0, np.float32)
    pix = project(vertex_map(depth, K), K)
    ys, xs = np.mgrid[0:30, 0:40]
    assert np.allclose(pix[..., 0], xs, atol=1e-3) and np.allclose(pix[..., 1], ys, atol=1e-3)


def test_normals_of_sphere_within_two_degrees_away_from_silhouette():
    K = intrinsics(120, 100, focal=110)
    centre = np.array([0.1, -0.05, 2.0])
    depth = sphere_range(K, 100, 120, centre, 0.7)
    mask = depth > 0
    vertices = vertex_map(depth, K)
    normals = normal_map(vertices, mask)
    truth = (vertices - centre) / 0.7
    # Away from the silhouette: the normal is not at grazing angle to the ray.
    rays = vertices / np.maximum(np.linalg.norm(vertices, axis=-1, keepdims=True), 1e-9)
    inner = mask & (np.sum(-rays * truth, axis=-1) > 0.5)
    cos = np.clip(np.sum(normals[inner] * truth[inner], axis=-1), -1, 1)
    assert inner.sum() > 1000
    assert np.degrees(np.arccos(cos)).max() < 2.0
    # Oriented towards the camera.
    assert (normals[inner][:, 2] < 0).all()


def test_normals_do_not_straddle_a_depth_discontinuity():
    K = intrinsics(40, 30)
    z = np.full((30, 40), 2.0, np.float32)
    z[:, 20:] = 4.0  # a step: two fronto-parallel planes
    depth = range_from_zdepth(z, K)
    normals = normal_map(vertex_map(depth, K), depth > 0)
    assert np.allclose(normals[1:-1, 1:-1, 2], -1.0, atol=1e-4)
