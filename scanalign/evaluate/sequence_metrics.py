"""Sequence measures: the absolute trajectory error of world poses after aligning the world
frames, and a fused cloud's distance to the object's mesh."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from scanalign.geometry.transforms import invert, make_transform, rotation_error_deg
from scanalign.register.global_registration import kabsch


@dataclass(frozen=True)
class TrajectoryErrors:
    """Absolute trajectory error of world poses after aligning the world frames.

    rotation_rmse_deg: RMS of the views' orientation errors; translation_rmse: RMS of
    their camera-centre distances (scene units) and in % of the object size; views: how
    many views were compared; per_view_deg: view id -> orientation error (degrees).
    """

    rotation_rmse_deg: float
    translation_rmse: float
    translation_rmse_pct: float
    views: int
    per_view_deg: dict[int, float]


def align_worlds(T_est: dict[int, np.ndarray], T_gt: dict[int, np.ndarray]) -> np.ndarray:
    """(4, 4) A (gt world <- estimated world) for T_world_from_view poses of common views.

    Rigid least squares on the camera centres (Horn / Kabsch, no scale) when 3 or more
    centres span a plane; else anchored at the lowest common view: A = T_gt T_est^-1.
    """
    common = sorted(set(T_est) & set(T_gt))
    est = np.stack([T_est[k][:3, 3] for k in common])
    gt = np.stack([T_gt[k][:3, 3] for k in common])
    spread = np.linalg.svd(est - est.mean(axis=0), compute_uv=False)
    if len(common) >= 3 and spread[1] > 1e-6 * max(spread[0], 1e-12):
        R, t = kabsch(est[None], gt[None])
        return make_transform(R[0], t[0])
    k = common[0]
    return T_gt[k] @ invert(T_est[k])


def trajectory_errors(T_est: dict[int, np.ndarray], T_gt: dict[int, np.ndarray],
                      size: float) -> TrajectoryErrors:
    """ATE of the views in T_est (T_world_from_view (4, 4) each) against T_gt after
    `align_worlds`; size: the object size (scene units)."""
    A = align_worlds(T_est, T_gt)
    common = sorted(set(T_est) & set(T_gt))
    aligned = {k: A @ T_est[k] for k in common}
    rot = {k: rotation_error_deg(aligned[k][:3, :3], T_gt[k][:3, :3]) for k in common}
    dist = np.array([np.linalg.norm(aligned[k][:3, 3] - T_gt[k][:3, 3]) for k in common])
    trans = float(np.sqrt(np.mean(dist**2)))
    return TrajectoryErrors(float(np.sqrt(np.mean(np.square(list(rot.values()))))), trans,
                            100.0 * trans / size, len(common), rot)


@dataclass(frozen=True)
class SurfaceErrors:
    """Distances of a fused cloud to the object's mesh (scene units and % of size).

    median / p90: of the cloud-to-mesh distances; chamfer: mean cloud-to-mesh plus mean
    mesh-to-cloud distance (the mesh sampled uniformly by area, so the parts no view
    saw, such as the base on the table, add to it).
    """

    median: float
    p90: float
    chamfer: float
    median_pct: float
    p90_pct: float
    chamfer_pct: float


def surface_errors(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, size: float,
                   seed: int = 0, samples: int = 20_000) -> SurfaceErrors:
    """SurfaceErrors of points (N, 3) against a mesh (V, 3) vertices, (F, 3) faces, all in
    one frame; `samples` mesh points drawn with `seed` for the mesh-to-cloud term."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                        o3d.core.Tensor(faces.astype(np.uint32)))
    to_mesh = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
    to_cloud = cKDTree(points).query(sample_surface(vertices, faces, samples, seed))[0]
    median, p90 = (float(v) for v in np.percentile(to_mesh, [50.0, 90.0]))
    chamfer = float(to_mesh.mean() + to_cloud.mean())
    return SurfaceErrors(median, p90, chamfer, *(100.0 * v / size for v in (median, p90, chamfer)))


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int) -> np.ndarray:
    """(count, 3) points uniform by area on a triangle mesh, seeded."""
    rng = np.random.default_rng(seed)
    tri = vertices[faces].astype(np.float64)
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    chosen = rng.choice(len(faces), size=count, p=area / area.sum())
    u, v = rng.random((2, count))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    a, b, c = tri[chosen, 0], tri[chosen, 1], tri[chosen, 2]
    return a + u[:, None] * (b - a) + v[:, None] * (c - a)
