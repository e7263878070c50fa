"""Shared fixtures: small analytic scans built in the test, no files from elsewhere."""

from __future__ import annotations

import numpy as np
import pytest

from scanalign.geometry.camera import normal_map, pixel_rays, vertex_map
from scanalign.scan import View


def intrinsics(width: int, height: int, focal: float = 60.0) -> np.ndarray:
    return np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1.0]])


def sphere_range(K: np.ndarray, height: int, width: int, centre, radius: float) -> np.ndarray:
    """Range depth (H, W) of a sphere seen from the origin; 0 where the ray misses it."""
    rays = pixel_rays(K, height, width)
    c = np.asarray(centre, dtype=np.float64)
    b = rays @ c
    disc = b**2 - (c @ c - radius**2)
    depth = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), 0.0)
    return depth.astype(np.float32)


def sphere_view(width=64, height=48, centre=(0.0, 0.0, 2.0), radius=0.6, seed=0) -> View:
    """A textured sphere in front of the camera, as a View with identity pose."""
    K = intrinsics(width, height)
    depth = sphere_range(K, height, width, centre, radius)
    mask = depth > 0
    normals = normal_map(vertex_map(depth, K), mask)
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, size=(height, width), dtype=np.uint8)
    return View(image=image, depth=depth, normals=normals, K=K, R=np.eye(3), t=np.zeros(3),
                light_pos=np.array([1.0, -1.0, 0.0]))


@pytest.fixture
def sphere() -> View:
    return sphere_view()
