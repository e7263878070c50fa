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


NOISE_SMOOTHING = ((0.15, 0), (0.3, 1))
"""(noise ratio, averaging radius): below 0.15 (rendered depth at 96x72 and more,
0.04-0.14; depth in millimetres at 0.5 m and 640x480 is 0.34-0.40) single
differences are kept, whose detail a window would blur (on 96x72 renders of detailed
objects a 3x3 average raised the median error from under 4 to 4.3 degrees); below 0.3
a 3x3 average; above, 5x5 (a depth sensor's 2 mm at 0.5 m at 160x128 is 0.4-0.5: single
differences 16-18 degrees off the true normal (median), 3x3 5-6, 5x5 4, and on the
rendered depth of the same views 2.3, 1.4 and 1.9)."""


TRIMMED_RMS_OF_NORMAL = 0.79
"""The RMS of the smallest 90 % of |x| for x ~ N(0, 1)."""
NOISE_SAMPLES = 20_000
"""Second differences `depth_noise_ratio` takes about this many of (it thins the grid)."""


def normal_map(
    vertices: np.ndarray, mask: np.ndarray, max_relative_jump: float = 0.05,
    smoothing_radius: int | None = None,
) -> np.ndarray:
    """Normals from a vertex map by central differences on the image grid, averaged over
    the (2 r + 1)^2 neighbourhood (r = smoothing_radius) on the same surface.

    A difference is used only when both neighbours are valid and their range differs
    from the centre by less than `max_relative_jump` of the centre's range, so depth
    discontinuities do not produce normals that straddle two surfaces; where the
    central difference is rejected a one-sided one is tried. The average takes the
    neighbours within the same range limit; smoothing_radius None picks it from the
    depth's noise (`depth_noise_ratio`, NOISE_SMOOTHING). Normals are oriented towards
    the camera (n . v < 0).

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
    if smoothing_radius is None:
        noise = depth_noise_ratio(v, mask, max_relative_jump)
        smoothing_radius = next((r for limit, r in NOISE_SMOOTHING if noise < limit),
                                NOISE_SMOOTHING[-1][1] + 1)
    if smoothing_radius > 0:
        n = _surface_average(n, ok, rng, smoothing_radius, max_relative_jump)
    return n.astype(np.float32)


def depth_noise_ratio(vertices: np.ndarray, mask: np.ndarray,
                      max_relative_jump: float = 0.05) -> float:
    """The depth's noise in point spacings: a robust spread of the range's second
    differences along rows and columns, each over its point spacing, divided by sqrt(6)
    (what independent noise of std s gives a second difference); on a smooth surface the
    true second difference is far below a spacing. The spread is the RMS of the smallest
    90 % over 0.79 (the std of a normal distribution); not a median, which depth
    quantised in millimetres makes 0 (most second differences are exactly 0 there).
    0 without three valid pixels in a line. Of large views, every k-th row (and column)
    is enough."""
    lines = max(1, round(float(np.sqrt(mask.sum() / NOISE_SAMPLES))))
    ratios = []
    for axis in (0, 1):
        # Differences along `axis`, on every `lines`-th line across it.
        across = [slice(None)] * 2
        across[1 - axis] = slice(None, None, lines)
        v = vertices[tuple(across)].astype(np.float64)
        valid = mask[tuple(across)]
        rng = np.linalg.norm(v, axis=-1)
        inner, before, after = ([slice(None)] * 2 for _ in range(3))
        inner[axis], before[axis], after[axis] = slice(1, -1), slice(None, -2), slice(2, None)
        r0, r1, r2 = rng[tuple(before)], rng[tuple(inner)], rng[tuple(after)]
        ok = valid[tuple(before)] & valid[tuple(inner)] & valid[tuple(after)]
        ok &= np.abs(r2 - r0) < max_relative_jump * r1
        spacing = np.linalg.norm(v[tuple(after)] - v[tuple(before)], axis=-1) / 2
        ok &= spacing > 0
        ratios.append((r0 - 2 * r1 + r2)[ok] / (np.sqrt(6.0) * spacing[ok]))
    ratios = np.sort(np.abs(np.concatenate(ratios)))
    if ratios.size == 0:
        return 0.0
    kept = ratios[:max(1, int(0.9 * ratios.size))]
    return float(np.sqrt(np.mean(kept**2)) / TRIMMED_RMS_OF_NORMAL)


def _surface_average(n: np.ndarray, ok: np.ndarray, rng: np.ndarray, radius: int,
                     max_relative_jump: float) -> np.ndarray:
    """(H, W, 3) unit normals averaged over the neighbours within `radius` pixels whose
    range is within max_relative_jump of the centre's; 0 where `ok` (H, W) is False.
    In float32: the average of unit vectors needs no more."""
    height, width = ok.shape
    # An invalid neighbour gets an infinite range: it is never on the centre's surface.
    padded_rng = np.pad(np.where(ok, rng, np.inf).astype(np.float32), radius, constant_values=np.inf)
    padded_n = np.pad(n.astype(np.float32), ((radius, radius), (radius, radius), (0, 0)))
    centre = rng.astype(np.float32)
    limit = (max_relative_jump * centre).astype(np.float32)
    total = np.zeros((height, width, 3), np.float32)
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            same = np.abs(padded_rng[dy:dy + height, dx:dx + width] - centre) < limit
            total += padded_n[dy:dy + height, dx:dx + width] * same[..., None]
    length = np.linalg.norm(total, axis=-1, keepdims=True)
    return np.where((ok & (length[..., 0] > 1e-6))[..., None], total / np.maximum(length, 1e-6), 0.0)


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
