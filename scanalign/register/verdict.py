"""Whether a refined pose is believed: fit, visibility consistency, agreement with its start."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from scanalign.geometry.camera import project
from scanalign.geometry.transforms import apply, invert, rotation_angle_deg
from scanalign.register.cloud import ScanCloud
from scanalign.register.icp import IcpResult
from scanalign.register.options import VerdictOptions

VISIBILITY_WEIGHT = 3
"""How much more the visibility violation counts in the score than fitness and RMSE:
a wrong pose on a symmetric object often fits as well as the right one, but puts
points where the other camera saw free space. Measured with every candidate refined
on 240 inconsistent-light pairs of training objects: the right candidate ranks first
on 217 pairs with weight 3, 216 with weight 1; weight 10 gains nothing more."""


SILHOUETTE_INCIDENCE_DEG = 70.0
"""A point the target camera sees more obliquely than this (between 70 and 110 degrees
of incidence) may project where the target has no depth without contradicting it:
depth sensors lose surfaces seen at grazing angles (the benchmark's sensor beyond 70
degrees). With the true poses of a 640x480 sensor sequence, 18-31 % of one view's
points fell outside the next one's silhouette, 1-2.4 % of them not edge-on. Points
facing away beyond the band still count: a pose turned upside down shows the target
camera the object's back (excusing those let one such pose pass on a clean scan)."""


@dataclass(frozen=True)
class Verdict:
    """The checks of one refined pose; `ok` when all pass.

    rmse_ratio: inlier RMSE over the final ICP distance; violation: see
    `visibility_violation`; correction_deg / correction_shift (fraction of the size):
    how far ICP moved the start pose, None when the start was uninformative.
    failures: every check that failed; soft: those of them (RMSE, correction) that a
    stronger piece of evidence may waive; waived: the soft failures waived, and why.
    """

    fitness: float
    rmse_ratio: float
    violation: float
    correction_deg: float | None
    correction_shift: float | None
    failures: tuple[str, ...]
    soft: tuple[str, ...] = ()
    waived: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.failures

    @property
    def summary(self) -> str:
        if not self.ok:
            return "; ".join(self.failures)
        return "ok" if not self.waived else f"ok ({'; '.join(self.waived)})"

    def waive_soft(self, reason: str) -> Verdict:
        """This verdict with its soft failures waived for `reason`; hard ones (fitness,
        visibility) stay."""
        if not self.soft:
            return self
        return replace(self, failures=tuple(f for f in self.failures if f not in self.soft),
                       soft=(), waived=tuple(f"{reason}: {f}" for f in self.soft))

    @property
    def score(self) -> float:
        """Ranks candidates: high fitness, low RMSE, few visibility violations (0..1)."""
        return (self.fitness * max(0.0, 1.0 - self.rmse_ratio)
                * (1.0 - self.violation) ** VISIBILITY_WEIGHT)


def judge(icp: IcpResult, T_init: np.ndarray, informative: bool, source: ScanCloud,
          target: ScanCloud, options: VerdictOptions) -> Verdict:
    """Check fitness, RMSE, visibility both ways and (if informative) the ICP correction."""
    T = icp.T_1_from_0
    rmse_ratio = icp.inlier_rmse / icp.distance if icp.fitness > 0 else 1.0
    tolerance = 2.0 * icp.distance
    violation = two_way_violation(source, target, T, tolerance)
    failures, soft = [], []
    if icp.fitness < options.min_fitness:
        failures.append(f"fitness {icp.fitness:.2f} < {options.min_fitness:.2f}")
    if rmse_ratio > options.max_rmse_ratio:
        soft.append(f"rmse/distance {rmse_ratio:.2f} > {options.max_rmse_ratio:.2f}")
    if violation > options.max_violation:
        failures.append(f"visibility violation {violation:.2f} > {options.max_violation:.2f}")
    angle = shift = None
    if informative:
        angle, shift = correction(T, T_init, source, target)
        if angle > options.max_correction_deg or shift > options.max_correction_shift:
            soft.append(f"ICP moved the start by {angle:.1f} deg, {shift:.1%} of size")
    if not icp.completed:  # a lost start, not refined to the end: never to be waived
        failures.append("ICP stopped after a coarse level")
    return Verdict(icp.fitness, rmse_ratio, violation, angle, shift, tuple(failures + soft),
                   tuple(soft))


def correction(T: np.ndarray, T_init: np.ndarray, source: ScanCloud,
               target: ScanCloud) -> tuple[float, float]:
    """How far T is from T_init (both (4, 4) T_1_from_0; how far refinement moved a start
    pose): (degrees, shift of the source centroid as a fraction of the object size)."""
    angle = rotation_angle_deg((T @ invert(T_init))[:3, :3])
    shift = _centroid_shift(source, T, T_init) / max(source.size, target.size)
    return angle, shift


def is_lost(T: np.ndarray, T_init: np.ndarray, source: ScanCloud, target: ScanCloud,
            options: VerdictOptions, margin: float = 1.5) -> bool:
    """Whether refinement has already moved a start `margin` times further than the
    verdict allows: the finer levels will not bring it back."""
    angle, shift = correction(T, T_init, source, target)
    return (angle > margin * options.max_correction_deg
            or shift > margin * options.max_correction_shift)


def contradicts_views(T: np.ndarray, source: ScanCloud, target: ScanCloud,
                      options: VerdictOptions, distance: float, margin: float = 1.5) -> bool:
    """Whether a pose after a coarse ICP level of correspondence `distance` (scene
    units) puts `margin` times the verdict's share of points where the other camera saw
    free space (measured at that level's tolerance, twice its distance). The finer
    levels, which cost most, polish; they do not bring such a pose back: of 950
    candidates refined by `align` and the classical pipeline on the benchmark's clean,
    sensor and 640x480 turntables (510 of them from FPFH + RANSAC), every one that passed
    its verdict had a violation of at most 0.09 after the coarse level, and none of the
    86 above 0.25 passed."""
    return two_way_violation(source, target, T, 2.0 * distance) > margin * options.max_violation


def _centroid_shift(source: ScanCloud, T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Distance between the source centroid mapped by two poses (scene units)."""
    centroid = source.sample.mean(axis=0)
    return float(np.linalg.norm(apply(T_a, centroid) - apply(T_b, centroid)))


def two_way_violation(source: ScanCloud, target: ScanCloud, T_target_from_source: np.ndarray,
                      tolerance: float) -> float:
    """The larger `visibility_violation` of the two views, each mapped into the other."""
    return max(visibility_violation(source, target, T_target_from_source, tolerance),
               visibility_violation(target, source, invert(T_target_from_source), tolerance))


def visibility_violation(source: ScanCloud, target: ScanCloud, T_target_from_source: np.ndarray,
                         tolerance: float) -> float:
    """Fraction of mapped source points that contradict what the target camera saw.

    Every point of the object projects inside the object's silhouette, and none lies in
    front of a surface the camera saw (it would have hidden that surface). A mapped
    source point contradicts the target view when it lies more than `tolerance` (scene
    units) in front of the target's surface along its ray, or, unless the target camera
    sees it edge-on (its normal beyond SILHOUETTE_INCIDENCE_DEG of the ray, facing the
    camera or away by less than as much), projects outside the target's silhouette
    (dilated by `tolerance` seen at the median range), where the target saw nothing.
    Uses the source's sample; returns 0..1 over the points that project inside the
    image.
    """
    points = apply(T_target_from_source, source.sample)
    normals = source.sample_normals @ T_target_from_source[:3, :3].T
    ahead = points[:, 2] > 1e-9
    points, normals = points[ahead], normals[ahead]
    height, width = target.depth.shape
    uv = np.rint(project(points, target.K)).astype(np.int64)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    if not inside.any():
        return 0.0
    uv, points, normals = uv[inside], points[inside], normals[inside]
    ranges = np.linalg.norm(points, axis=1)
    depth = target.depth[uv[:, 1], uv[:, 0]]
    silhouette = target.silhouette(_pixels(target, tolerance))[uv[:, 1], uv[:, 0]]
    in_front = (depth > 0) & (ranges < depth - tolerance)
    # Seen edge-on either way: a back face just beyond 90 degrees lies behind a grazing
    # front face near the outline, which the sensor lost too.
    grazing = (np.abs(np.sum(normals * points, axis=1))
               < ranges * np.cos(np.radians(SILHOUETTE_INCIDENCE_DEG)))
    return float(np.mean(in_front | (~grazing & ~silhouette)))


def _pixels(cloud: ScanCloud, length: float) -> int:
    """`length` (scene units) in pixels at the view's median range, at least 1."""
    median_range = float(np.median(cloud.depth[cloud.depth > 0]))
    return max(1, int(np.ceil(length * cloud.K[0, 0] / median_range)))
