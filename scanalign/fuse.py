"""Merging aligned views into one cloud (voxel grid averaging); optional Poisson mesh."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import open3d as o3d

from scanalign.geometry.transforms import apply
from scanalign.register.cloud import object_size
from scanalign.scan import View

# Distinct colours for per-view colouring (Tableau 10), R, G, B in 0..1.
_PALETTE = np.array([
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
]) / 255.0


@dataclass(frozen=True)
class FuseOptions:
    """voxel: grid size in scene units, None = the views' median point spacing but no
    finer than `min_voxel` (a fraction of the object size: dense scans would otherwise
    give millions of points); color_by: "intensity" (the gray image) or "view"."""

    voxel: float | None = None
    min_voxel: float = 0.0025
    color_by: Literal["intensity", "view"] = "intensity"


@dataclass(frozen=True)
class MeshOptions:
    """Poisson reconstruction: octree depth; vertices farther than max_distance voxels
    of the fused cloud from its nearest point (the surface Poisson invents where no view
    saw anything: the closed bottom of a turntable scan) are cut (None: none are).

    Why distance and not Poisson's density: cutting the 5 % least dense vertices, as
    this did before, also cut surface the scans had seen, sparse or grazing-lit parts (on
    the example, 0.75 % of the fused points then lay over 2 voxels from the mesh, up to
    5 % of the object's size away; 0.01 % at 3 voxels), and a fixed share is wrong for a
    scan with more or less unseen surface than that."""

    depth: int = 8
    max_distance: float | None = 3.0


@dataclass(frozen=True)
class FusedCloud:
    """The merged cloud in the world frame.

    points: (N, 3) float32 scene units; normals: (N, 3) float32 unit, pointing towards
    the cameras that saw them; colors: (N, 3) float32 R, G, B in 0..1;
    view_ids: (N,) int32 the view that gave most of each point; voxel: grid size used.
    """

    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    view_ids: np.ndarray
    voxel: float

    def to_open3d(self) -> o3d.geometry.PointCloud:
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points.astype(np.float64)))
        cloud.normals = o3d.utility.Vector3dVector(self.normals.astype(np.float64))
        cloud.colors = o3d.utility.Vector3dVector(self.colors.astype(np.float64))
        return cloud


def view_palette(view_ids: np.ndarray) -> np.ndarray:
    """(N,) view numbers -> (N, 3) R, G, B in 0..1, cycling through ten colours."""
    return _PALETTE[np.asarray(view_ids) % len(_PALETTE)]


def point_spacing(view: View) -> float:
    """A view's median point spacing: the pixel footprint at the median range (scene units)."""
    fx, fy = view.K[0, 0], view.K[1, 1]
    return float(np.median(view.depth[view.mask]) / np.sqrt(fx * fy))


def fuse_views(views: Sequence[View], T_world_from_view: Sequence[np.ndarray],
               options: FuseOptions | None = None,
               view_ids: Sequence[int] | None = None) -> FusedCloud:
    """Transform every view to the world, merge, and average per voxel.

    T_world_from_view: one (4, 4) per view; view_ids: the views' numbers (for the
    per-view colours and `FusedCloud.view_ids`), default 0..len-1.
    """
    options = options or FuseOptions()
    view_ids = list(range(len(views))) if view_ids is None else list(view_ids)
    parts = [_world_samples(v, T, k)
             for v, T, k in zip(views, T_world_from_view, view_ids, strict=True)]
    points, normals, to_camera, gray, ids = (np.concatenate(a) for a in zip(*parts, strict=True))
    voxel = options.voxel or max(float(np.median([point_spacing(v) for v in views])),
                                 options.min_voxel * object_size(points))
    inverse, counts = _voxel_index(points, voxel)
    n_voxels = len(counts)
    dominant = _dominant_view(inverse, ids, n_voxels)
    if options.color_by == "view":
        colors = view_palette(dominant)
    else:
        colors = np.repeat(_voxel_sum(gray[:, None], inverse, n_voxels) / counts[:, None], 3, 1)
    return FusedCloud(
        points=(_voxel_sum(points, inverse, n_voxels) / counts[:, None]).astype(np.float32),
        normals=_oriented_normals(normals, to_camera, inverse, n_voxels).astype(np.float32),
        colors=colors.astype(np.float32), view_ids=dominant.astype(np.int32), voxel=voxel)


def _oriented_normals(normals, to_camera, inverse, n_voxels) -> np.ndarray:
    """Per-voxel mean normal, flipped to face the mean direction to the cameras; (M, 3)."""
    summed = _voxel_sum(normals, inverse, n_voxels)
    flip = np.sum(summed * _voxel_sum(to_camera, inverse, n_voxels), axis=1) < 0
    summed[flip] *= -1
    return summed / np.maximum(np.linalg.norm(summed, axis=1, keepdims=True), 1e-12)


def _world_samples(view: View, T_world_from_view: np.ndarray, view_id: int):
    """World points, normals, unit directions to the camera, gray (0..1) and view ids."""
    mask = view.mask & (np.linalg.norm(view.normals, axis=-1) > 0.5)
    points = apply(T_world_from_view, view.vertices()[mask].astype(np.float64))
    normals = view.normals[mask].astype(np.float64) @ T_world_from_view[:3, :3].T
    to_camera = T_world_from_view[:3, 3] - points
    to_camera /= np.linalg.norm(to_camera, axis=1, keepdims=True)
    gray = view.image[mask].astype(np.float64) / 255.0
    return points, normals, to_camera, gray, np.full(len(points), view_id)


def _voxel_index(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel of each point as (inverse (N,) into the occupied voxels, counts (M,))."""
    cells = np.floor(points / voxel).astype(np.int64)
    cells -= cells.min(axis=0)
    extent = cells.max(axis=0) + 1
    keys = (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    return inverse.ravel(), counts


def _voxel_sum(values: np.ndarray, inverse: np.ndarray, n_voxels: int) -> np.ndarray:
    """Per-voxel sums of (N, C) values -> (M, C)."""
    return np.stack([np.bincount(inverse, values[:, c], n_voxels)
                     for c in range(values.shape[1])], axis=1)


def _dominant_view(inverse: np.ndarray, ids: np.ndarray, n_voxels: int) -> np.ndarray:
    """The most frequent view id in each voxel, (M,)."""
    labels, codes = np.unique(ids, return_inverse=True)
    pair_keys, pair_counts = np.unique(inverse * len(labels) + codes.ravel(), return_counts=True)
    voxel_of_pair = pair_keys // len(labels)
    order = np.lexsort((-pair_counts, voxel_of_pair))
    first = order[np.r_[True, np.diff(voxel_of_pair[order]) != 0]]
    dominant = np.empty(n_voxels, dtype=np.int64)
    dominant[voxel_of_pair[first]] = labels[pair_keys[first] % len(labels)]
    return dominant


def poisson_mesh(cloud: FusedCloud,
                 options: MeshOptions | None = None) -> o3d.geometry.TriangleMesh:
    """A Poisson surface of the cloud, with the surface far from its points removed."""
    options = options or MeshOptions()
    # One thread: with several, the octree's order varies and a run can differ from the
    # next by a triangle; one is as fast here (2.7-3.9 s either way at depth 8, 8 views).
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            cloud.to_open3d(), depth=options.depth, n_threads=1)
    if options.max_distance is not None:
        vertices = o3d.geometry.PointCloud(mesh.vertices)
        distances = np.asarray(vertices.compute_point_cloud_distance(cloud.to_open3d()))
        mesh.remove_vertices_by_mask(distances > options.max_distance * cloud.voxel)
    mesh.compute_vertex_normals()
    if mesh.has_vertex_colors():
        # Poisson's interpolated colours overshoot 1 by rounding; Open3D's PLY writer would
        # warn on stdout and clamp them.
        mesh.vertex_colors = o3d.utility.Vector3dVector(np.clip(np.asarray(mesh.vertex_colors), 0.0, 1.0))
    return mesh
