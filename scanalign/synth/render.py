"""Render one view of a mesh: range depth, camera-frame normals and a shaded grayscale
image over a background, plus the exact surface points that the flows are made from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scanalign.geometry.camera import normal_map, pixel_rays, vertex_map
from scanalign.geometry.raycast import MeshCaster
from scanalign.scan import View
from scanalign.synth.backgrounds import Background
from scanalign.synth.noise import ValueNoise
from scanalign.synth.sampling import Camera
from scanalign.synth.shading import Material, Sensor, expose, shade
from scanalign.synth.textures import Albedo

SHADOW_NEAR = 1e-4
"""Fraction of the point-to-light segment skipped, so a point does not shadow itself."""


@dataclass(frozen=True)
class Appearance:
    """What one scene looks like apart from geometry and light position."""

    albedo: Albedo
    material: Material
    sensor: Sensor
    background: Background


@dataclass(frozen=True)
class Realism:
    """Optional depth-sensor artefacts (all off by default).

    depth_noise: std of range noise at 1 m, metres, growing with range squared;
    grazing_deg: depth is missing where the ray meets the surface at more than this
    angle from its normal (90 = off); dropout: fraction of valid pixels lost in holes.
    With any of them on, the normals are computed from the faulty depth, as a
    recording's are: a sensor gives no normals.
    """

    depth_noise: float = 0.0
    grazing_deg: float = 90.0
    dropout: float = 0.0

    @property
    def active(self) -> bool:
        return self.depth_noise > 0 or self.grazing_deg < 90 or self.dropout > 0


@dataclass
class RenderedView:
    """view: the View as written; points: (H, W, 3) float32 object-frame surface points
    (0 where no surface); hit: (H, W) bool surface seen; holes: (H, W) bool surface
    pixels whose depth the sensor model removed."""

    view: View
    points: np.ndarray
    hit: np.ndarray
    holes: np.ndarray


def object_camera(camera: Camera, R_world_from_object: np.ndarray) -> Camera:
    """The same camera with extrinsics from the object frame (X_cam = R' X_obj + t)."""
    return Camera(camera.K, camera.R @ R_world_from_object, camera.t, camera.width,
                  camera.height)


def render_view(caster: MeshCaster, R_world_from_object: np.ndarray, camera: Camera,
                light: np.ndarray, appearance: Appearance, rng: np.random.Generator,
                realism: Realism = Realism()) -> RenderedView:
    """Render the object (at the origin, turned by R_world_from_object (3, 3)) seen by
    `camera` (world extrinsics) under a point light at world position `light` (3,)."""
    h, w = camera.height, camera.width
    rays_cam = pixel_rays(camera.K, h, w).reshape(-1, 3)
    cam_obj = object_camera(camera, R_world_from_object)
    eye = cam_obj.centre
    dirs = rays_cam @ cam_obj.R  # rows: R^T ray, the ray in the object frame
    hits = caster.cast(eye, dirs)
    hit = hits.hit
    points = eye + dirs[hit] * hits.t[hit, None]
    flip = np.sum(hits.face_normals[hit] * dirs[hit], axis=1) > 0  # back faces: turn round
    normals_obj = np.where(flip[:, None], -hits.normals[hit], hits.normals[hit])
    light_obj = R_world_from_object.T @ light
    lit = ~caster.blocked(points, np.broadcast_to(light_obj, points.shape), near=SHADOW_NEAR)
    radiance = np.empty(h * w, np.float32)
    radiance[~hit] = appearance.background((rays_cam @ camera.R)[~hit])  # world directions
    radiance[hit] = shade(points, normals_obj, appearance.albedo(points), eye, light_obj, lit,
                          appearance.material, float(np.linalg.norm(light_obj)))
    image = expose(radiance.reshape(h, w), appearance.sensor, rng)
    depth = np.zeros(h * w, np.float32)
    depth[hit] = hits.t[hit]
    normals = np.zeros((h * w, 3), np.float32)
    normals[hit] = normals_obj @ cam_obj.R.T
    holes = _sensor_holes(rng, realism, normals, rays_cam, hit, (h, w))
    depth[hit] += _depth_noise(rng, realism, depth[hit])
    depth[holes.ravel()] = 0.0
    depth, normals = depth.reshape(h, w), normals.reshape(h, w, 3)
    if realism.active:  # a sensor gives no normals: from its faulty depth, as a recording's
        normals = normal_map(vertex_map(depth, camera.K), depth > 0)
    all_points = np.zeros((h * w, 3), np.float32)
    all_points[hit] = points
    view = View(image=image, depth=depth, normals=normals,
                K=camera.K.copy(), R=camera.R.copy(), t=camera.t.copy(),
                light_pos=np.asarray(light, np.float64).copy())
    return RenderedView(view, all_points.reshape(h, w, 3), hit.reshape(h, w), holes)


def _depth_noise(rng, realism: Realism, ranges: np.ndarray) -> np.ndarray:
    if realism.depth_noise <= 0:
        return np.zeros_like(ranges)
    return (rng.normal(0, 1, ranges.shape) * realism.depth_noise * ranges**2).astype(np.float32)


def _sensor_holes(rng, realism: Realism, normals: np.ndarray, rays: np.ndarray,
                  hit: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: surface pixels without depth, from grazing angles and random blobs."""
    holes = np.zeros(hit.shape, bool)
    if realism.grazing_deg < 90:
        cos_angle = -np.sum(normals * rays, axis=1)
        holes |= hit & (cos_angle < np.cos(np.radians(realism.grazing_deg)))
    if realism.dropout > 0 and hit.any():
        h, w = shape
        ys, xs = np.mgrid[0:h, 0:w]
        blob = max(w / 25.0, 2.0)  # hole size in pixels, a fixed share of the image
        grid = np.stack([xs.ravel(), ys.ravel(), np.zeros(h * w)], 1) / blob
        field = ValueNoise(rng, 16).fbm(grid, 1.0, 2)
        threshold = np.quantile(field[hit], 1 - realism.dropout)
        holes |= hit & (field > threshold)
    return holes.reshape(shape)
