"""A view's points as Open3D clouds for registration: camera frame, view normals, voxel levels."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import open3d as o3d

from scanalign.scan import View

SAMPLE_POINTS = 20_000


def object_size(points: np.ndarray) -> float:
    """Bounding-box diagonal of (N, 3) points, robust to strays (1st-99th percentiles)."""
    lo, hi = np.percentile(points, [1.0, 99.0], axis=0)
    return float(np.linalg.norm(hi - lo))


def sequence_size(views) -> float:
    """The object size a sequence is registered and measured in: the median over its
    views of `object_size` of their points (a view that sees the object end-on would
    make a single view's too small)."""
    return float(np.median([object_size(v.points()) for v in views]))


SAMPLING_STRIDE = 8
"""Pixels apart at which `ScanCloud.sampling` measures the grid: range noise of std s
adds about 2 s^2 / k^2 to a squared spacing measured k pixels apart, so at 8 it is 64
times smaller than between neighbours (640x480 with a sensor's noise: 0.0049 of the
object size between neighbours, 0.0020 at 8 pixels, 0.0018 without the noise; clean
views measure the same at 1 and 8 within 2 %)."""
DENOISING_VOXEL = 1.5
"""A voxel at least this many sampling spacings wide merges points (and averages their
noise) even where noise has widened the measured spacing beyond it."""
MAX_SOURCE_POINTS = 20_000
"""ICP moves a cloud of at most about this many points (`ScanCloud.source_at`): beyond
it each point costs a nearest-neighbour search per iteration and adds no constraint the
others lack (a view at 160x128 never has this many)."""


def grid_spacing(vertices: np.ndarray, mask: np.ndarray, stride: int = 1) -> float:
    """Median distance between valid pixels `stride` apart (along rows and columns) of a
    vertex map, over the stride: the spacing of neighbouring pixels' points.

    vertices: (H, W, 3), mask: (H, W) bool. Depth jumps are rare enough not to move the
    median. Returns scene units; NaN without two valid pixels that far apart.
    """
    steps = []
    for axis in (0, 1):
        n = vertices.shape[axis]
        a = vertices.take(range(n - stride), axis=axis)
        b = vertices.take(range(stride, n), axis=axis)
        both = mask.take(range(n - stride), axis=axis) & mask.take(range(stride, n), axis=axis)
        steps.append(np.linalg.norm(a[both] - b[both], axis=-1) / stride)
    steps = np.concatenate(steps)
    return float(np.median(steps)) if steps.size else float("nan")


def sampling_spacing(vertices: np.ndarray, mask: np.ndarray) -> float:
    """`grid_spacing` measured SAMPLING_STRIDE pixels apart, on every (stride / 2)-th row
    and column only: the same median within 2 % on the benchmark's views, and at 640x480
    2 ms a view instead of 25. vertices: (H, W, 3), mask: (H, W) bool; scene units, NaN
    without two valid pixels that far apart."""
    step = SAMPLING_STRIDE // 2
    return grid_spacing(vertices[::step, ::step], mask[::step, ::step], stride=2) / step


def to_open3d(points: np.ndarray, normals: np.ndarray) -> o3d.geometry.PointCloud:
    """(N, 3) points and unit normals -> an Open3D cloud (float64 copies)."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    cloud.normals = o3d.utility.Vector3dVector(normals.astype(np.float64))
    return cloud


@dataclass
class ScanCloud:
    """One view ready for registration.

    full: the view's valid points with their normals (camera frame, scene units);
    size: the object size used for every relative length (scene units);
    spacing: median distance of neighbouring pixels' points (scene units), which range
    noise widens; sampling: the same measured SAMPLING_STRIDE pixels apart, almost free
    of the noise (at most `spacing`);
    sample, sample_normals: (M, 3) float64 at most SAMPLE_POINTS of the points, evenly
    strided, and their normals, for the verdict's visibility check, with depth: (H, W)
    the view's range map (0 = no data) and K: (3, 3) its intrinsics.
    Downsampled levels, ICP sources, FPFH features and dilated masks are computed on
    first use and cached.
    """

    full: o3d.geometry.PointCloud
    size: float
    spacing: float
    sampling: float
    sample: np.ndarray
    sample_normals: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    _levels: dict[float, o3d.geometry.PointCloud] = field(default_factory=dict, repr=False)
    _sources: dict[float, o3d.geometry.PointCloud] = field(default_factory=dict, repr=False)
    _features: dict[float, tuple] = field(default_factory=dict, repr=False)
    _silhouettes: dict[int, np.ndarray] = field(default_factory=dict, repr=False)

    @classmethod
    def from_view(cls, view: View, size: float | None = None) -> ScanCloud:
        """Points and normals of the view's valid pixels; `size` defaults to the view's own."""
        mask = view.mask & (np.linalg.norm(view.normals, axis=-1) > 0.5)
        vertices = view.vertices()
        points, normals = vertices[mask], view.normals[mask]
        size = size if size is not None else object_size(points)
        stride = max(1, len(points) // SAMPLE_POINTS)
        spacing = grid_spacing(vertices, mask)
        sampling = sampling_spacing(vertices, mask)
        # A view too small or sparse for pixels 8 apart has no sampling of its own (NaN).
        sampling = min(spacing, sampling) if np.isfinite(sampling) else spacing
        return cls(to_open3d(points, normals), size, spacing, sampling,
                   points[::stride].astype(np.float64), normals[::stride].astype(np.float64),
                   view.depth, np.asarray(view.K, dtype=np.float64))

    def keeps_every_point(self, voxel: float) -> bool:
        """Whether `at(voxel)` is the full cloud: a voxel no larger than the point spacing,
        unless it is DENOISING_VOXEL sampling spacings wide, where noise has widened the
        spacing: there it thins the cloud and averages some of the noise (on a sensor's
        640x480 sequences a view's 85 000 points became 64 000 at the finest ICP level,
        and the median view error went from 0.213 to 0.195 degrees, 5 % faster)."""
        return voxel <= self.spacing and voxel < DENOISING_VOXEL * self.sampling

    def at(self, voxel: float) -> o3d.geometry.PointCloud:
        """The cloud downsampled to `voxel` (scene units); the full cloud where
        `keeps_every_point`."""
        if self.keeps_every_point(voxel):
            return self.full
        if voxel not in self._levels:
            level = self.full.voxel_down_sample(voxel)
            level.normalize_normals()
            self._levels[voxel] = level
        return self._levels[voxel]

    def source_at(self, voxel: float) -> o3d.geometry.PointCloud:
        """The cloud ICP moves at a level of `voxel` (scene units): `at(voxel)`, or where
        that holds more than MAX_SOURCE_POINTS points, the full cloud averaged over voxels
        wide enough for about that many (a surface's count falls with the square of the
        voxel, which a level that keeps every point has at the sampling spacing). The
        target keeps `at(voxel)`, so the surface fitted to is as fine as before.
        On a sensor's 640x480 views that gives 20 000 to 27 000 points, the noise filling
        more voxels than the area would. Averaging, not skipping, points: on those
        sequences (60 000 points a view at the finest level) the median view error was
        0.185 degrees against 0.195 with every point, and 0.224 keeping every third."""
        level = self.at(voxel)
        count = len(level.points)
        if count <= MAX_SOURCE_POINTS:
            return level
        if voxel not in self._sources:
            wider = max(voxel, self.sampling) * np.sqrt(count / MAX_SOURCE_POINTS)
            source = self.full.voxel_down_sample(wider)
            source.normalize_normals()
            self._sources[voxel] = source
        return self._sources[voxel]

    def features(self, voxel: float, radius: float, max_nn: int):
        """(cloud, FPFH feature) at `voxel`, with features over `radius` (scene units)."""
        if voxel not in self._features:
            cloud = self.at(voxel)
            fpfh = o3d.pipelines.registration.compute_fpfh_feature(
                cloud, o3d.geometry.KDTreeSearchParamHybrid(radius, max_nn))
            self._features[voxel] = (cloud, fpfh)
        return self._features[voxel]

    def silhouette(self, radius_px: int) -> np.ndarray:
        """(H, W) bool: the view's mask dilated by `radius_px` pixels."""
        if radius_px not in self._silhouettes:
            size = 2 * radius_px + 1
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
            dilated = cv2.dilate((self.depth > 0).astype(np.uint8), kernel) > 0
            self._silhouettes[radius_px] = dilated
        return self._silhouettes[radius_px]
