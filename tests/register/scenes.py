"""Tiny synthetic turntable scans for the registration, graph, fusion and pipeline tests.

A bumpy, elongated blob (no symmetry) sits at the world origin; cameras look at it from
a ring around the world y axis (the turntable axis, world up = -y as in OpenCV). Each
view is ray-cast with Open3D into a View per FORMAT.md (range depth, camera-frame
normals towards the camera, gray shading as the image).
"""

from __future__ import annotations

import functools

import numpy as np
import open3d as o3d

from scanalign.geometry.transforms import (
    apply,
    axis_angle_to_matrix,
    look_at,
    make_transform,
    rotation_error_deg,
)
from scanalign.scan import View

UP = np.array([0.0, -1.0, 0.0])


def bumpy_blob(subdivisions: int = 5) -> o3d.geometry.TriangleMesh:
    """An icosphere displaced by a few sinusoids and stretched: size about 2.4."""
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=40)
    v = np.asarray(mesh.vertices)
    x, y, z = v.T
    r = 1.0 + 0.15 * np.sin(5 * x + 1) * np.cos(4 * y) + 0.1 * np.sin(7 * z + 3 * x)
    r += 0.25 * np.exp(-((x - 0.6) ** 2 + (y - 0.5) ** 2) * 8)
    v = v * r[:, None] * np.array([1.1, 0.8, 0.7])
    mesh.vertices = o3d.utility.Vector3dVector(v)
    mesh.compute_vertex_normals()
    return mesh


def ring_extrinsics(angle_deg: float, distance: float = 3.0, height: float = 1.2):
    """World-to-camera (R, t) of a camera on the ring at `angle_deg` about world y."""
    a = np.radians(angle_deg)
    eye = np.array([distance * np.sin(a), -height, -distance * np.cos(a)])
    return look_at(eye, np.zeros(3), UP)


def intrinsics(width: int, height: int, fov_deg: float = 48.0) -> np.ndarray:
    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def render_view(mesh, R, t, K, width: int, height: int) -> View:
    """Ray-cast `mesh` from the camera (R, t world-to-camera) into a View."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    xs, ys = np.meshgrid(np.arange(width), np.arange(height))
    pix = np.stack([xs, ys, np.ones_like(xs)], -1).astype(np.float64)
    rays_cam = pix @ np.linalg.inv(K).T
    rays_cam /= np.linalg.norm(rays_cam, axis=-1, keepdims=True)
    centre = -R.T @ t
    rays = np.concatenate([np.broadcast_to(centre, rays_cam.shape), rays_cam @ R], -1)
    hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
    depth = hit["t_hit"].numpy()
    mask = np.isfinite(depth)
    normals = hit["primitive_normals"].numpy() @ R.T
    normals[np.sum(normals * rays_cam, -1) > 0] *= -1
    shade = np.clip(-np.sum(normals * rays_cam, -1), 0, 1)
    depth = np.where(mask, depth, 0).astype(np.float32)
    normals = np.where(mask[..., None], normals, 0).astype(np.float32)
    image = np.where(mask, 30 + 200 * shade, 0).astype(np.uint8)
    return View(image=image, depth=depth, normals=normals, K=K, R=R, t=t)


def turntable(n_views: int, step_deg: float, width: int = 96, height: int = 80,
              start_deg: float = 0.0) -> list[View]:
    """`n_views` views `step_deg` apart on the ring, with ground-truth R, t."""
    mesh = bumpy_blob()
    K = intrinsics(width, height)
    views = []
    for k in range(n_views):
        R, t = ring_extrinsics(start_deg + k * step_deg)
        views.append(render_view(mesh, R, t, K, width, height))
    return views


def gt_T_1_from_0(view0: View, view1: View) -> np.ndarray:
    """Ground-truth T_1_from_0 of two views (FORMAT.md)."""
    T_cam0_from_world = make_transform(view0.R, view0.t)
    T_cam1_from_world = make_transform(view1.R, view1.t)
    return T_cam1_from_world @ np.linalg.inv(T_cam0_from_world)


@functools.lru_cache(maxsize=8)
def cached_turntable(n_views: int, step_deg: float, width: int = 96, height: int = 80,
                     start_deg: float = 0.0) -> tuple[View, ...]:
    """`turntable`, rendered once per test session; do not modify the views."""
    return tuple(turntable(n_views, step_deg, width, height, start_deg))


def cloud_pair(step_deg: float, start_deg: float = 0.0):
    """(view0, view1, source cloud, target cloud at the source's size) of one turntable step."""
    from scanalign.register import ScanCloud

    view0, view1 = cached_turntable(2, step_deg, start_deg=start_deg)
    source = ScanCloud.from_view(view0)
    return view0, view1, source, ScanCloud.from_view(view1, source.size)


def perturbed(T_1_from_0: np.ndarray, view0: View, angle_deg: float,
              axis=(1.0, 1.0, 0.0), shift: float = 0.0) -> np.ndarray:
    """T_1_from_0 rotated by `angle_deg` about an axis through the object's centre (in the
    view-1 camera frame) and moved by `shift` along x (scene units)."""
    centre = apply(T_1_from_0, view0.points()).mean(axis=0)
    R = axis_angle_to_matrix(np.asarray(axis), np.radians(angle_deg))
    return make_transform(R, centre - R @ centre + [shift, 0.0, 0.0]) @ T_1_from_0


def pose_errors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in scene units)."""
    return (rotation_error_deg(T_est[:3, :3], T_gt[:3, :3]),
            float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3])))


TABLE_Y = 1.05
"""World y of the table top the blob stands on (world up is -y; the blob reaches 1.04)."""


def in_a_room(view: View, table_half_width: float = 1.5, table_far: float = 4.5,
              wall_z: float = 6.0) -> View:
    """The view as a real recording would see it: the blob on a table (the world plane
    y = TABLE_Y, seen where camera |x| < table_half_width and z < table_far) in front of
    a wall at camera z = `wall_z`. Table and wall stand still with the camera while the
    object turns (the table's plane is square to the turn's axis), so they look the same
    in every view."""
    from scanalign.geometry.camera import pixel_rays

    h, w = view.shape
    rays = pixel_rays(view.K, h, w)
    # Table: n.X + o = 0 in the camera frame, n = R UP, through R (0, TABLE_Y, 0) + t.
    normal = view.R @ UP
    offset = -normal @ (view.R @ np.array([0.0, TABLE_Y, 0.0]) + view.t)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_table = -offset / (rays @ normal)
        s_wall = wall_z / rays[..., 2]
    on_table = (s_table > 0) & np.isfinite(s_table)
    seen = rays * np.where(on_table, s_table, 0)[..., None]
    on_table &= (np.abs(seen[..., 0]) < table_half_width) & (seen[..., 2] < table_far)
    table = np.where(on_table, s_table, np.inf)
    wall = np.where(s_wall > 0, s_wall, np.inf)
    obj = np.where(view.mask, view.depth, np.inf)
    depth = np.minimum(np.minimum(obj, table), wall)
    which = np.argmin(np.stack([obj, table, wall]), axis=0)
    normals = view.normals.copy()
    normals[which == 1] = -normal * np.sign(offset)  # towards the camera (origin)
    normals[which == 2] = (0.0, 0.0, -1.0)
    image = np.where(which == 0, view.image, np.where(which == 1, 90, 160)).astype(np.uint8)
    return View(image=image, depth=np.where(np.isfinite(depth), depth, 0).astype(np.float32),
                normals=normals.astype(np.float32), K=view.K, R=view.R, t=view.t)
