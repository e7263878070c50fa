import numpy as np
import pytest

from scanalign.geometry.camera import (
    depth_noise_ratio,
    normal_map,
    project,
    range_from_zdepth,
    vertex_map,
)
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


def _noisy_sphere(noise_spacings: float, seed: int = 0):
    """(vertices, mask, true normals) of a sphere whose range has Gaussian noise of
    `noise_spacings` point spacings."""
    K = intrinsics(160, 128, focal=190)
    centre = np.array([0.0, 0.0, 0.5])
    depth = sphere_range(K, 128, 160, centre, 0.12)
    mask = depth > 0
    spacing = 0.5 / 190  # the range over the focal length: one pixel's footprint
    noisy = depth + mask * np.random.default_rng(seed).normal(0, noise_spacings * spacing, depth.shape)
    vertices = vertex_map(noisy.astype(np.float32), K)
    truth = (vertex_map(depth, K) - centre) / 0.12
    return vertices, mask, truth


def _median_error_deg(normals, truth, mask) -> float:
    rays_facing = mask & (truth[..., 2] < -0.5)  # away from the silhouette
    cos = np.clip(np.sum(normals[rays_facing] * truth[rays_facing], axis=-1), -1, 1)
    return float(np.median(np.degrees(np.arccos(cos))))


@pytest.mark.parametrize("noise", [0.0, 0.25, 0.5])
def test_depth_noise_is_measured_in_point_spacings(noise):
    vertices, mask, _ = _noisy_sphere(noise)
    assert depth_noise_ratio(vertices, mask) == pytest.approx(noise, abs=0.05 + 0.15 * noise)


def test_noisy_depth_gets_normals_averaged_over_its_surface():
    vertices, mask, truth = _noisy_sphere(0.45)
    single = _median_error_deg(normal_map(vertices, mask, smoothing_radius=0), truth, mask)
    averaged = _median_error_deg(normal_map(vertices, mask), truth, mask)
    assert single > 10.0
    assert averaged < 0.4 * single


def test_very_noisy_depth_gets_its_range_averaged_before_the_normals():
    # 1.75 spacings of noise (a sensor's 3.7 mm at 640x480): the normals' own average
    # drops most neighbours as another surface, whatever its radius.
    vertices, mask, truth = _noisy_sphere(1.75)
    alone = min(_median_error_deg(normal_map(vertices, mask, smoothing_radius=r), truth, mask)
                for r in (2, 4, 6))
    assert alone > 15.0
    assert _median_error_deg(normal_map(vertices, mask), truth, mask) < 0.4 * alone


def test_range_average_keeps_a_plate_apart_from_the_wall_behind_it():
    # A plate 10 % in front of a wall, both facing the camera, noise 1.5 spacings:
    # averaged across the edge, the range would ramp and tilt the normals there by
    # some 70 degrees.
    K = intrinsics(160, 128, focal=190)
    z = np.full((128, 160), 0.6)
    z[:, 80:] = 0.54
    depth = range_from_zdepth(z.astype(np.float32), K)
    noisy = depth + np.random.default_rng(0).normal(0, 1.5 * 0.6 / 190, depth.shape)
    normals = normal_map(vertex_map(noisy.astype(np.float32), K), depth > 0)
    edge = normals[20:-20, 78:82].reshape(-1, 3)
    errors = np.degrees(np.arccos(np.clip(edge @ np.array([0.0, 0.0, -1.0]), -1, 1)))
    assert np.median(errors) < 15.0


def test_clean_depth_keeps_single_differences():
    vertices, mask, _ = _noisy_sphere(0.0)
    np.testing.assert_array_equal(normal_map(vertices, mask),
                                  normal_map(vertices, mask, smoothing_radius=0))


def test_averaging_keeps_to_one_face_of_a_crease():
    # A ridge: two planes about 80 degrees apart meet at the middle columns (x = 59.5).
    # Two pixels from it, a 5x5 window reaches the other face, whose normals it leaves out.
    K = intrinsics(120, 100, focal=110)
    xs = (np.arange(120) - K[0, 2]) / K[0, 0]
    z = 0.5 + 0.5 * np.abs(xs)[None, :].repeat(100, 0)
    depth = range_from_zdepth(z.astype(np.float32), K)
    vertices = vertex_map(depth, K)
    face = normal_map(vertices, depth > 0, smoothing_radius=0)[50, 70]
    averaged = normal_map(vertices, depth > 0, smoothing_radius=2)[5:-5, 61]
    errors = np.degrees(np.arccos(np.clip(averaged @ face, -1, 1)))
    assert errors.max() < 2.0  # 12 degrees when the other face is averaged in
