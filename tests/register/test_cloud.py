"""ScanCloud: a view's points for registration, sizes relative to the object."""

import dataclasses

import numpy as np
import open3d as o3d
import pytest

import scanalign.register.cloud as cloud_module
from scanalign.register.cloud import DENOISING_VOXEL, ScanCloud, object_size
from tests.register.scenes import cached_turntable


@pytest.fixture(scope="module")
def view():
    return cached_turntable(2, 30)[0]


class TestObjectSize:
    def test_box_diagonal(self):
        rng = np.random.default_rng(0)
        points = rng.uniform([0, 0, 0], [3, 4, 12], size=(20000, 3))
        assert object_size(points) == pytest.approx(13.0, rel=0.03)

    def test_ignores_a_few_strays(self):
        rng = np.random.default_rng(1)
        points = rng.uniform(-1, 1, size=(5000, 3))
        strays = np.vstack([points, [[100.0, 100.0, 100.0]] * 10])
        assert object_size(strays) == pytest.approx(object_size(points), rel=0.05)


class TestScanCloud:
    def test_points_and_normals_of_the_valid_pixels(self, view):
        cloud = ScanCloud.from_view(view)
        points = np.asarray(cloud.full.points)
        normals = np.asarray(cloud.full.normals)
        assert len(points) == view.mask.sum()
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-4)
        # Normals face the camera at the origin.
        assert np.mean(np.sum(normals * points, axis=1) < 0) > 0.99
        assert 0 < cloud.spacing < 0.05 * cloud.size

    def test_given_size_is_kept(self, view):
        assert ScanCloud.from_view(view, size=7.0).size == 7.0

    def test_levels_are_cached_and_coarser(self, view):
        cloud = ScanCloud.from_view(view)
        coarse = cloud.at(0.05 * cloud.size)
        assert cloud.at(0.05 * cloud.size) is coarse
        assert len(coarse.points) < len(cloud.full.points) / 4
        assert cloud.at(cloud.spacing / 2) is cloud.full

    def test_range_noise_widens_the_spacing_but_not_the_sampling(self, view):
        clean = ScanCloud.from_view(view)
        rng = np.random.default_rng(0)
        noise = rng.normal(0.0, 2.5 * clean.spacing, view.depth.shape).astype(np.float32)
        noisy_view = dataclasses.replace(view, depth=np.where(view.mask, view.depth + noise, 0.0))
        noisy = ScanCloud.from_view(noisy_view, clean.size)
        assert noisy.spacing > 2.0 * clean.spacing
        assert noisy.sampling == pytest.approx(clean.sampling, rel=0.15)
        assert clean.sampling == pytest.approx(clean.spacing, rel=0.05)
        # Below the widened spacing, a voxel DENOISING_VOXEL sampling spacings wide thins
        # the noisy cloud; a narrower one keeps every point.
        wide = DENOISING_VOXEL * noisy.sampling
        assert wide < noisy.spacing
        assert len(noisy.at(wide).points) < 0.9 * len(noisy.full.points)
        assert noisy.at(0.9 * wide) is noisy.full

    def test_a_view_too_small_for_the_sampling_stride_falls_back_to_its_spacing(self, view):
        mask = np.zeros_like(view.mask)
        mask[40:44, 40:44] = view.mask[40:44, 40:44]
        tiny = dataclasses.replace(view, depth=np.where(mask, view.depth, 0.0))
        cloud = ScanCloud.from_view(tiny, 1.0)
        assert np.isfinite(cloud.sampling) and cloud.sampling == cloud.spacing


def _noisy(view, clean: ScanCloud, std_spacings: float):
    """The view with Gaussian range noise of `std_spacings` point spacings (seeded)."""
    noise = np.random.default_rng(0).normal(0.0, std_spacings * clean.spacing, view.depth.shape)
    return dataclasses.replace(view, depth=np.where(view.mask, view.depth + noise, 0.0).astype(np.float32))


class TestIcpSource:
    def test_a_level_within_the_cap_is_moved_as_it_is(self, view):
        cloud = ScanCloud.from_view(view)
        assert len(cloud.full.points) <= cloud_module.MAX_SOURCE_POINTS
        for voxel in (cloud.spacing / 2, 0.01 * cloud.size):
            assert cloud.source_at(voxel) is cloud.at(voxel)

    def test_a_level_over_the_cap_is_averaged_down_towards_the_cap(self, view, monkeypatch):
        clean = ScanCloud.from_view(view)
        noisy = ScanCloud.from_view(_noisy(view, clean, 1.0), clean.size)
        cap = len(noisy.full.points) // 4
        monkeypatch.setattr(cloud_module, "MAX_SOURCE_POINTS", cap)
        voxel = noisy.spacing / 2  # keeps every point: the target is the full cloud
        source = noisy.source_at(voxel)
        assert noisy.at(voxel) is noisy.full
        # Noise a spacing deep fills more voxels than the surface's area would: about
        # twice the cap here, within a third of it on a sensor's 640x480 views.
        assert 0.5 * cap < len(source.points) < 0.6 * len(noisy.full.points)
        assert noisy.source_at(voxel) is source
        np.testing.assert_allclose(np.linalg.norm(np.asarray(source.normals), axis=1), 1.0, atol=1e-6)
        # Averaged, not picked: most of its points are means of several, none of the view's.
        tree = o3d.geometry.KDTreeFlann(noisy.full)
        picked = [tree.search_knn_vector_3d(p, 1)[2][0] < 1e-12 for p in np.asarray(source.points)]
        assert np.mean(picked) < 0.5
