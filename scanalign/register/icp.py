"""Coarse-to-fine point-to-plane ICP (Open3D legacy API, faster than the tensor one)."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from scanalign.register.cloud import ScanCloud
from scanalign.register.options import IcpOptions, IcpStage

_reg = o3d.pipelines.registration


@dataclass(frozen=True)
class IcpResult:
    """A refined pose and how well it fits.

    T_1_from_0: (4, 4) maps source (view 0) camera points to target (view 1) ones;
    fitness: fraction of source points with a target point within `distance`;
    inlier_rmse: RMS distance of those pairs (scene units);
    distance: the final level's correspondence distance (scene units);
    information: (6, 6) information matrix of the pose (Open3D's, for the pose graph),
    measured on first use: only the winning candidate of a pair needs it;
    completed: False when refinement stopped after a coarser level (see `refine_icp`).
    """

    T_1_from_0: np.ndarray
    fitness: float
    inlier_rmse: float
    distance: float
    measure_information: Callable[[], np.ndarray] = field(repr=False, compare=False)
    completed: bool = True

    @functools.cached_property
    def information(self) -> np.ndarray:
        return self.measure_information()


def _information(source: ScanCloud, target: ScanCloud, voxel: float, distance: float,
                 T: np.ndarray) -> Callable[[], np.ndarray]:
    return lambda: np.asarray(_reg.get_information_matrix_from_point_clouds(
        source.source_at(voxel), target.at(voxel), distance, T))


def level_distance(distance: float, size: float, spacing: float, spacing_factor: float) -> float:
    """A level's correspondence distance in scene units: a fraction of the size, never
    below `spacing_factor` point spacings."""
    return max(distance * size, spacing_factor * spacing)


def _level(stage: IcpStage, source: ScanCloud, target: ScanCloud,
           options: IcpOptions) -> tuple[float, float]:
    """(voxel, correspondence distance) of an ICP level, in scene units."""
    size = max(source.size, target.size)
    spacing = max(source.spacing, target.spacing)
    return stage.voxel * size, level_distance(stage.distance, size, spacing, options.spacing_factor)


def evaluate_pose(source: ScanCloud, target: ScanCloud, T: np.ndarray,
                  options: IcpOptions) -> IcpResult:
    """The fit of T_1_from_0 as it is (no iteration), measured as at ICP's last level."""
    voxel, distance = _level(options.stages[-1], source, target, options)
    T = np.asarray(T, dtype=np.float64)
    result = _reg.evaluate_registration(source.source_at(voxel), target.at(voxel), distance, T)
    return IcpResult(T.copy(), result.fitness, result.inlier_rmse, distance,
                     _information(source, target, voxel, distance, T.copy()))


def refine_icp(source: ScanCloud, target: ScanCloud, T_init: np.ndarray,
               options: IcpOptions,
               keep_going: Callable[[np.ndarray, float], bool] | None = None) -> IcpResult:
    """Refine T_1_from_0 (source -> target) from `T_init` level by level.

    keep_going(T, the level's correspondence distance) after each level but the last:
    False stops there (completed=False), so a start that is already lost does not pay
    for the fine levels, which cost most.
    """
    T = np.asarray(T_init, dtype=np.float64)
    estimation = _reg.TransformationEstimationPointToPlane()
    completed = True
    levels = _distinct_levels(source, target, options)
    for level, (voxel, distance, iterations) in enumerate(levels):
        criteria = _reg.ICPConvergenceCriteria(1e-6, 1e-6, iterations)
        result = _reg.registration_icp(source.source_at(voxel), target.at(voxel), distance, T,
                                       estimation, criteria)
        T = np.array(result.transformation)
        last = level == len(levels) - 1
        if not last and keep_going is not None and not keep_going(T, distance):
            completed = False
            break
    return IcpResult(T, result.fitness, result.inlier_rmse, distance,
                     _information(source, target, voxel, distance, T), completed)


def _distinct_levels(source: ScanCloud, target: ScanCloud,
                     options: IcpOptions) -> list[tuple[float, float, int]]:
    """(voxel, correspondence distance, iterations) per level, in scene units, a level
    that poses the same problem as the one before merged into it (iterations added):
    on sparse scans the finer voxels keep every point and the distance is held at its
    floor of point spacings, and a second ICP call on the same clouds at the same
    distance only rebuilds the search tree (at 160x128 the two finest levels coincide)."""
    levels: list[tuple[float, float, int]] = []
    for stage in options.stages:
        voxel, distance = _level(stage, source, target, options)
        if levels and _same_clouds(source, target, levels[-1][0], voxel) \
                and distance == levels[-1][1]:
            levels[-1] = (levels[-1][0], distance, levels[-1][2] + stage.iterations)
        else:
            levels.append((voxel, distance, stage.iterations))
    return levels


def _same_clouds(source: ScanCloud, target: ScanCloud, voxel_a: float, voxel_b: float) -> bool:
    """Both voxel sizes give both views' full clouds (neither is downsampled)."""
    return all(cloud.keeps_every_point(voxel) for voxel in (voxel_a, voxel_b) for cloud in (source, target))
