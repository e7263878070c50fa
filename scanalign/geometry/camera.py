"""Camera geometry on the image grid: rays, vertex maps, normals, projection.

Conventions (FORMAT.md): pixel (x, y) = (column, row), OpenCV camera frame,
depth is the *range* along the pixel ray.
"""

from __future__ import annotations

import functools

import numpy as np


def pixel_rays(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """Unit ray directions of every pixel.

    K: (3, 3) intrinsics. Returns (H, W, 3) float64 unit vectors in the camera frame,
    read-only: the rays of one camera are computed once and shared (a 640x480 sequence
    asks for them dozens of times).
    """
    K = np.asarray(K, dtype=np.float64)
    return _pixel_rays(K.tobytes(), height, width)


@functools.lru_cache(maxsize=8)
def _pixel_rays(K_bytes: bytes, height: int, width: int) -> np.ndarray:
    K = np.frombuffer(K_bytes, dtype=np.float64).reshape(3, 3)
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pix = np.stack([xs, ys, np.ones_like(xs)], axis=-1)
    rays = pix @ np.linalg.inv(K).T
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    rays.flags.writeable = False
    return rays


def vertex_map(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """V(x, y) = K^-1 (x, y, 1) / ||K^-1 (x, y, 1)|| * D(x, y).

    depth: (H, W) range in scene units, 0 = no data. Returns (H, W, 3) float32,
    zero where depth is 0.
    """
    height, width = depth.shape
    vertices = pixel_rays(K, height, width) * depth[..., None]
    return vertices.astype(np.float32)


def range_from_zdepth(zdepth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Convert z-depth (distance along the optical axis) to range depth.

    zdepth: (H, W), 0 = no data. Returns (H, W) float32.
    """
    height, width = zdepth.shape
    rays = pixel_rays(K, height, width)
    return (zdepth / rays[..., 2]).astype(np.float32)


def normal_map(
    vertices: np.ndarray, mask: np.ndarray, max_relative_jump: float = 0.05
) -> np.ndarray:
    """Normals from a vertex map by central differences on the image grid.

    A difference is used only when both neighbours are valid and their range differs
    from the centre by less than `max_relative_jump` of the centre's range, so depth
    discontinuities do not produce normals that straddle two surfaces; where the
    central difference is rejected a one-sided one is tried. Normals are oriented
    towards the camera (n . v < 0).

    vertices: (H, W, 3); mask: (H, W) bool. Returns (H, W, 3) float32 unit vectors,
    zero where no normal could be computed.
    """
    v = vertices.astype(np.float64)
    rng = np.linalg.norm(v, axis=-1)
    du = _grid_derivative(v, rng, mask, axis=1, max_relative_jump=max_relative_jump)
    dv = _grid_derivative(v, rng, mask, axis=0, max_relative_jump=max_relative_jump)
    n = np.cross(du, dv)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    ok = mask & (length[..., 0] > 1e-12)
    n = np.where(ok[..., None], n / np.maximum(length, 1e-12), 0.0)
    flip = np.sum(n * v, axis=-1) > 0
    n[flip] *= -1
    return n.astype(np.float32)


def _grid_derivative(v, rng, mask, axis, max_relative_jump):
    """Derivative of the vertex map along one grid axis; (H, W, 3), 0 where unknown."""
    fwd = np.roll(v, -1, axis=axis)
    bwd = np.roll(v, 1, axis=axis)
    fwd_ok = np.roll(mask, -1, axis=axis) & mask
    bwd_ok = np.roll(mask, 1, axis=axis) & mask
    # np.roll wraps around: the border pixels have no neighbour on one side.
    edge_last = [slice(None)] * 2
    edge_first = [slice(None)] * 2
    edge_last[axis] = -1
    edge_first[axis] = 0
    fwd_ok[tuple(edge_last)] = False
    bwd_ok[tuple(edge_first)] = False
    limit = max_relative_jump * rng
    fwd_ok &= np.abs(np.roll(rng, -1, axis=axis) - rng) < limit
    bwd_ok &= np.abs(np.roll(rng, 1, axis=axis) - rng) < limit
    central = (fwd - bwd) / 2.0
    forward = fwd - v
    backward = v - bwd
    d = np.where((fwd_ok & bwd_ok)[..., None], central, 0.0)
    d = np.where((fwd_ok & ~bwd_ok)[..., None], forward, d)
    d = np.where((~fwd_ok & bwd_ok)[..., None], backward, d)
    return d


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Project camera-frame points to pixels.

    points: (..., 3) with z > 0. Returns (..., 2) pixel coordinates (x, y).
    """
    uvw = points @ K.T
    return uvw[..., :2] / uvw[..., 2:3]
