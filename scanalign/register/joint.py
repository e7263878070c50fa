"""Joint refinement: each aligned view registered again against the other views at once.

Pairwise ICP on a pair that overlaps little (90-degree turntable steps) can slide along
the surface and settle a degree or more off with a good fitness; the pose graph then
spreads that error over the loop instead of removing it. Against the union of the views
that look at the same side of the object, a view is held by both of its neighbours at
the same time, which pins the slide.

The views are visited in turn (Gauss-Seidel: a view meets the others' latest poses);
the root view stays where it is, so the world frame does not move.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from scanalign.geometry.transforms import rotation_angle_deg
from scanalign.register.cloud import ScanCloud
from scanalign.register.icp import level_distance
from scanalign.register.options import JointOptions

_reg = o3d.pipelines.registration
MIN_POINTS = 3  # fewer points fix no pose


@dataclass(frozen=True)
class JointResult:
    """T_world_from_view: view id -> (4, 4) after refinement (the views given);
    turn_deg and shift: view id -> the rotation (degrees) and the move of the view's
    centre (fraction of the object size) from its given pose to its refined one;
    held: views a pass would have moved beyond the limits, which keep their given pose."""

    T_world_from_view: dict[int, np.ndarray]
    turn_deg: dict[int, float]
    shift: dict[int, float]
    held: tuple[int, ...]

    @property
    def largest_turn_deg(self) -> float:
        return max(self.turn_deg.values())

    @property
    def largest_shift(self) -> float:
        return max(self.shift.values())


def refine_jointly(clouds: Mapping[int, ScanCloud], T_world_from_view: Mapping[int, np.ndarray],
                   root: int, options: JointOptions | None = None) -> JointResult:
    """Refine every view's T_world_from_view (4, 4) but the root's by point-to-plane ICP
    of its cloud (`ScanCloud.source_at`: a dense one averaged down) against the union of
    its neighbours' clouds in the world frame (the views whose optical axes lie within
    options.neighbour_angle_deg of its own).

    clouds: view id -> its ScanCloud (camera frame), for at least the views posed.
    Raises ValueError for a root without a pose, a posed view without a cloud, or a
    pose that is not (4, 4).
    """
    options = options or JointOptions()
    _check(clouds, T_world_from_view, root)
    ids = sorted(T_world_from_view)
    size = max(clouds[k].size for k in ids)
    spacing = max(clouds[k].spacing for k in ids)
    distance = level_distance(options.distance, size, spacing, options.spacing_factor)
    downsampled = {k: clouds[k].at(options.voxel * size) for k in ids}
    sources = {k: clouds[k].source_at(options.voxel * size) for k in ids}
    centres = {k: _centre(downsampled[k]) for k in ids}
    given = {k: np.asarray(T_world_from_view[k], np.float64) for k in ids}
    poses, held = dict(given), set()
    for _ in range(options.rounds):
        moved = False
        for k in ids:
            if k == root or k in held:
                continue
            neighbours = _neighbours(k, poses, options.neighbour_angle_deg)
            refined = _refine_view(sources[k], downsampled, neighbours, poses[k], poses, distance, options)
            turn, shift = _motion(given[k], refined, centres[k], size)
            if turn > options.max_correction_deg or shift > options.max_correction_shift:
                # A polish that moves this far has slid to another fit: the view keeps
                # its given pose from now on, and the others fit that.
                held.add(k)
                poses[k] = given[k]
                continue
            step_turn, step_shift = _motion(poses[k], refined, centres[k], size)
            moved |= step_turn > options.converged_deg or step_shift > options.converged_shift
            poses[k] = refined
        if not moved:
            break
    motion = {k: _motion(given[k], poses[k], centres[k], size) for k in ids}
    return JointResult(poses, {k: m[0] for k, m in motion.items()},
                       {k: m[1] for k, m in motion.items()}, tuple(sorted(held)))


def _check(clouds: Mapping[int, ScanCloud], T_world_from_view: Mapping[int, np.ndarray],
           root: int) -> None:
    if root not in T_world_from_view:
        raise ValueError(f"root view {root} has no pose among views {sorted(T_world_from_view)}")
    missing = sorted(set(T_world_from_view) - set(clouds))
    if missing:
        raise ValueError(f"views {missing} have a pose but no cloud")
    for k, T in T_world_from_view.items():
        if np.shape(T) != (4, 4):
            raise ValueError(f"view {k}: T_world_from_view has shape {np.shape(T)}, not (4, 4)")


def _neighbours(k: int, T_world_from_view: Mapping[int, np.ndarray], max_angle_deg: float) -> list[int]:
    """The views other than k whose optical axis (camera +z, world frame) lies within
    max_angle_deg of view k's: the ones that see the same side of the object."""
    axis = T_world_from_view[k][:3, 2]
    cos_limit = np.cos(np.radians(max_angle_deg))
    return [j for j, T in T_world_from_view.items() if j != k and T[:3, 2] @ axis >= cos_limit]


def _refine_view(source: o3d.geometry.PointCloud, downsampled: Mapping[int, o3d.geometry.PointCloud],
                 neighbours: list[int], T_start: np.ndarray, T_world_from_view: Mapping[int, np.ndarray],
                 distance: float, options: JointOptions) -> np.ndarray:
    """The view's T_world_from_view (4, 4) after ICP of its `source` cloud (view frame)
    from T_start against its neighbours' clouds (world frame); T_start when it or they
    have too few points to fix one."""
    others = o3d.geometry.PointCloud()
    for j in neighbours:
        others += o3d.geometry.PointCloud(downsampled[j]).transform(T_world_from_view[j])
    if len(others.points) < MIN_POINTS or len(source.points) < MIN_POINTS:
        return T_start
    criteria = _reg.ICPConvergenceCriteria(1e-7, 1e-7, options.iterations)
    result = _reg.registration_icp(source, others, distance, T_start,
                                   _reg.TransformationEstimationPointToPlane(), criteria)
    return np.array(result.transformation)


def _centre(cloud: o3d.geometry.PointCloud) -> np.ndarray:
    """(4,) homogeneous mean of the cloud's points (view frame); the origin if empty."""
    points = np.asarray(cloud.points)
    return np.append(points.mean(axis=0) if len(points) else np.zeros(3), 1.0)


def _motion(T_before: np.ndarray, T_after: np.ndarray, centre: np.ndarray,
            size: float) -> tuple[float, float]:
    """(rotation in degrees, move of `centre` (4,) as a fraction of `size`) from
    T_before (4, 4) to T_after (4, 4), both world-from-view."""
    turn = rotation_angle_deg(T_before[:3, :3].T @ T_after[:3, :3])
    return turn, float(np.linalg.norm((T_after @ centre - T_before @ centre)[:3])) / size
