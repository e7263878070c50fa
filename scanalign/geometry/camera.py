"""Camera geometry on the image grid: rays, vertex maps, normals, projection.

Conventions (FORMAT.md): pixel (x, y) = (column, row), OpenCV camera frame,
depth is the *range* along the pixel ray.
"""

from __future__ import annotations

import functools
import math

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


NOISE_SMOOTHING = ((0.15, 0), (0.3, 1), (math.inf, 2))
"""(noise ratio, averaging radius): below 0.15 single differences are kept, whose detail
a window would blur (rendered depth measures 0.02-0.08 from 64x48 up); below 0.3 a
3x3 average; above, 5x5 (depth in millimetres at 0.5 m and 640x480 measures 0.32-0.39,
a depth sensor's 2 mm at 0.5 m at 160x128 0.40-0.50: there single differences are
16-18 degrees off the true normal (median), 3x3 averages 5-6, 5x5 4, and on the
rendered depth of the same views 2.3, 1.4 and 1.9)."""


RANGE_SMOOTHING_ABOVE = 0.8
"""Above this noise ratio the normals' own average fails: most neighbours' noisy normals
lie beyond SAME_SURFACE_DEG of the centre's, so it averages almost nothing. The range is
then averaged first, over radius r = round(noise), and the normals of the averaged range
over 2 r. Median normal errors on a knot seen by the benchmark's sensor at 0.7 m:
- 640x480 (noise 1.75): any normal average alone 42-57 degrees; range radius 2 and
  normal radius 4: 5.7 (p90 21); range 3 or 4: 5.7-6.5 (p90 26-35, curved parts blur);
- 320x240 (noise 1.14): normal averages alone 20-28; range 1 and normal 2: 7.7;
- 160x128 (noise 0.61): the normal average of radius 2 alone 10.5, range 1 and normal
  2: 11.5 (the object is a few pixels across and its curvature counts more)."""


FAR_AWAY = -1e30
SAME_SURFACE_DEG = 60.0
"""A neighbour whose own normal turns further from the centre's lies on another surface
(the other face of a crease). Tighter would drop noisy neighbours: at 45 degrees the
sensor's normals were 5.3 degrees off (median) instead of 4.5."""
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
    depth's noise (`depth_noise_ratio`, NOISE_SMOOTHING), and for very noisy depth
    averages the range first (RANGE_SMOOTHING_ABOVE). Normals are oriented towards the
    camera (n . v < 0).

    vertices: (H, W, 3); mask: (H, W) bool. Returns (H, W, 3) float32 unit vectors,
    zero where no normal could be computed.
    """
    normals = np.zeros(vertices.shape, np.float32)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return normals
    # Only the object's box: a turntable object fills a fraction of a recording's frame.
    box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    normals[box] = _normal_map(vertices[box], mask[box], max_relative_jump, smoothing_radius)
    return normals


def _normal_map(vertices: np.ndarray, mask: np.ndarray, max_relative_jump: float,
                smoothing_radius: int | None) -> np.ndarray:
    """`normal_map` of a vertex map (H, W, 3) and mask (H, W); (H, W, 3) float32."""
    v = vertices.astype(np.float64)
    rng = np.linalg.norm(v, axis=-1)
    if smoothing_radius is None:
        v, rng, smoothing_radius = _denoised(v, rng, mask, max_relative_jump)
    du = _grid_derivative(v, rng, mask, axis=1, max_relative_jump=max_relative_jump)
    dv = _grid_derivative(v, rng, mask, axis=0, max_relative_jump=max_relative_jump)
    n = np.cross(du, dv)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    ok = mask & (length[..., 0] > 1e-12)
    n = np.where(ok[..., None], n / np.maximum(length, 1e-12), 0.0)
    flip = np.sum(n * v, axis=-1) > 0
    n[flip] *= -1
    if smoothing_radius > 0:
        n = _surface_average(n, ok, rng, smoothing_radius, max_relative_jump)
    return n.astype(np.float32)


def _denoised(v: np.ndarray, rng: np.ndarray, mask: np.ndarray,
              max_relative_jump: float) -> tuple[np.ndarray, np.ndarray, int]:
    """(vertices (H, W, 3), range (H, W), normal averaging radius) for the depth's noise:
    the range averaged first above RANGE_SMOOTHING_ABOVE, else as given."""
    noise = depth_noise_ratio(v, mask, max_relative_jump)
    if noise <= RANGE_SMOOTHING_ABOVE:
        return v, rng, next(r for limit, r in NOISE_SMOOTHING if noise < limit)
    range_radius = round(noise)
    smoothed = _range_average(rng, mask, range_radius, max_relative_jump)
    v = v * np.divide(smoothed, rng, out=np.zeros_like(rng), where=rng > 0)[..., None]
    return v, smoothed, 2 * range_radius


def depth_noise_ratio(vertices: np.ndarray, mask: np.ndarray,
                      max_relative_jump: float = 0.05) -> float:
    """The depth's noise in point spacings: a robust spread of the range's fourth
    differences (1, -4, 6, -4, 1) along rows and columns, each over its point spacing,
    divided by sqrt(70) (what independent noise of std s gives one); a fourth difference
    cancels a surface's curvature, which a second difference of a small rendered object
    mistakes for noise (0.24 on a sphere 4 pixels in radius). The spread is the RMS of
    the smallest 90 % over 0.79 (the std of a normal distribution); not a median, which
    depth quantised in millimetres makes 0 (most differences are exactly 0 there).
    0 without five valid pixels in a line. Of large views, every k-th row (and column)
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
        if rng.shape[axis] < 5:
            continue
        r = [_tap(rng, axis, k) for k in range(5)]
        ok = np.logical_and.reduce([_tap(valid, axis, k) for k in range(5)])
        ok &= np.abs(r[4] - r[0]) < max_relative_jump * r[2]
        spacing = np.linalg.norm(_tap(v, axis, 3) - _tap(v, axis, 1), axis=-1) / 2
        ok &= spacing > 0
        fourth = r[0] - 4 * r[1] + 6 * r[2] - 4 * r[3] + r[4]
        ratios.append(fourth[ok] / (np.sqrt(70.0) * spacing[ok]))
    ratios = np.sort(np.abs(np.concatenate(ratios))) if ratios else np.zeros(0)
    if ratios.size == 0:
        return 0.0
    kept = ratios[:max(1, int(0.9 * ratios.size))]
    return float(np.sqrt(np.mean(kept**2)) / TRIMMED_RMS_OF_NORMAL)


def _tap(a: np.ndarray, axis: int, k: int) -> np.ndarray:
    """Tap k (0..4) of a 5-tap difference along `axis` of a (H, W, ...) map: a[k : n - 4 + k]."""
    index = [slice(None)] * a.ndim
    index[axis] = slice(k, a.shape[axis] - 4 + k)
    return a[tuple(index)]


def _range_average(rng: np.ndarray, mask: np.ndarray, radius: int,
                   max_relative_jump: float) -> np.ndarray:
    """(H, W) range averaged over a (2 radius + 1)^2 window, along rows and then columns,
    over the valid neighbours within max_relative_jump of the centre's range (a sensor's
    noise lies far inside it, a depth jump outside); 0 where `mask` (H, W) is False."""
    centre = np.where(mask, rng, FAR_AWAY)
    near = max_relative_jump * rng
    smoothed = centre
    for axis in (1, 0):
        total, count = np.zeros_like(rng), np.zeros_like(rng)
        for neighbour, neighbour_range in zip(_shifted(smoothed, axis, radius, FAR_AWAY),
                                              _shifted(centre, axis, radius, FAR_AWAY)):
            same = np.abs(neighbour_range - centre) < near
            total += np.where(same, neighbour, 0.0)
            count += same
        smoothed = np.where(mask, total / np.maximum(count, 1), FAR_AWAY)
    return np.where(mask, smoothed, 0.0)


def _shifted(a: np.ndarray, axis: int, radius: int, fill: float):
    """The 2 radius + 1 neighbours of every pixel of `a` (H, W, ...) along image `axis`
    (0 rows, 1 columns), from -radius to +radius, each an array shaped like `a`; `fill`
    beyond the border."""
    padding = [(0, 0)] * a.ndim
    padding[axis] = (radius, radius)
    padded = np.pad(a, padding, constant_values=fill)
    for shift in range(2 * radius + 1):
        window = [slice(None)] * a.ndim
        window[axis] = slice(shift, shift + a.shape[axis])
        yield padded[tuple(window)]


def _surface_average(n: np.ndarray, ok: np.ndarray, rng: np.ndarray, radius: int,
                     max_relative_jump: float) -> np.ndarray:
    """(H, W, 3) unit normals averaged over a (2 radius + 1)^2 window, along rows and then
    columns, over the neighbours on the centre's surface: their range within
    max_relative_jump of the centre's and their normal within SAME_SURFACE_DEG of the
    centre's (the other face of a crease is another surface; a plate less than
    max_relative_jump in front of a wall is one surface with it, for the differences
    too); 0 where `ok` (H, W) is False. In float32: the average of unit vectors needs
    no more."""
    centre = n.astype(np.float32)
    near = (max_relative_jump * rng).astype(np.float32)
    # An invalid neighbour gets a range no surface has: it is never on the centre's.
    ranges = np.where(ok, rng, FAR_AWAY).astype(np.float32)
    cos_limit = np.float32(np.cos(np.radians(SAME_SURFACE_DEG)))
    smoothed = centre
    for axis in (1, 0):
        total = np.zeros_like(centre)
        for neighbour, neighbour_normal, neighbour_range in zip(
                _shifted(smoothed, axis, radius, 0.0), _shifted(centre, axis, radius, 0.0),
                _shifted(ranges, axis, radius, FAR_AWAY)):
            same = np.abs(neighbour_range - ranges) < near
            same &= np.einsum("ijk,ijk->ij", neighbour_normal, centre) > cos_limit
            total += neighbour * same[..., None]
        smoothed = total
    length = np.linalg.norm(smoothed, axis=-1, keepdims=True)
    return np.where((ok & (length[..., 0] > 1e-6))[..., None], smoothed / np.maximum(length, 1e-6), 0.0)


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
