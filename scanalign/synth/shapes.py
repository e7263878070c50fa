"""Mesh building blocks: radial (star-shaped) surfaces, tubes along curves, surfaces of
revolution, merging and normalising. Shapes are built in units of about 1 and scaled by
`normalise`."""

from __future__ import annotations

import functools

import numpy as np
import trimesh

from scanalign.geometry.raycast import vertex_normals


@functools.lru_cache(maxsize=4)
def _icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(sphere.vertices, np.float64), np.asarray(sphere.faces, np.int64)


def sphere_directions(subdivisions: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Unit vertex directions (V, 3) and faces (F, 3) of an icosphere (5 -> 20 480 faces)."""
    dirs, faces = _icosphere(subdivisions)
    return dirs.copy(), faces


def displace(vertices: np.ndarray, faces: np.ndarray, amount: np.ndarray) -> np.ndarray:
    """Move each vertex by `amount` (V,) along its normal; returns (V, 3)."""
    return vertices + vertex_normals(vertices, faces) * amount[:, None]


def grid_mesh(rings: np.ndarray, wrap_rows: bool, caps: bool) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate rings of points: rings (M, S, 3), each ring closed around S.

    wrap_rows: connect the last ring to the first (a closed tube). caps: close both end
    rings with a fan around their centre. Returns vertices (V, 3), faces (F, 3).
    """
    m, s = rings.shape[:2]
    idx = np.arange(m * s).reshape(m, s)
    rows = m if wrap_rows else m - 1
    a = idx[:rows]
    b = idx[(np.arange(rows) + 1) % m]
    a1, b1 = np.roll(a, -1, axis=1), np.roll(b, -1, axis=1)
    faces = np.concatenate([np.stack([a, b, b1], -1).reshape(-1, 3),
                            np.stack([a, b1, a1], -1).reshape(-1, 3)])
    vertices = rings.reshape(-1, 3)
    if caps and not wrap_rows:
        centres = np.stack([rings[0].mean(0), rings[-1].mean(0)])
        c0, c1 = len(vertices), len(vertices) + 1
        ring0, ring1 = idx[0], idx[-1]
        fan0 = np.stack([np.full(s, c0), np.roll(ring0, -1), ring0], -1)
        fan1 = np.stack([np.full(s, c1), ring1, np.roll(ring1, -1)], -1)
        vertices = np.concatenate([vertices, centres])
        faces = np.concatenate([faces, fan0, fan1])
    return vertices, faces


def curve_frames(curve: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Parallel-transport normal and binormal (M, 3) each along a curve (M, 3).

    For a closed curve the frame's twist mismatch at the seam is spread along the curve.
    """
    if closed:
        tangents = np.roll(curve, -1, 0) - np.roll(curve, 1, 0)
    else:
        tangents = np.gradient(curve, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    seed = np.eye(3)[np.argmin(np.abs(tangents[0]))]
    normal = np.cross(tangents[0], seed)
    normals = np.empty_like(curve)
    for i, tangent in enumerate(tangents):
        normal = normal - np.dot(normal, tangent) * tangent
        normal /= np.linalg.norm(normal)
        normals[i] = normal
    binormals = np.cross(tangents, normals)
    if closed:
        n_end = normals[-1] - np.dot(normals[-1], tangents[0]) * tangents[0]
        twist = np.arctan2(np.dot(np.cross(n_end, normals[0]), tangents[0]),
                           np.dot(n_end, normals[0]))
        angle = twist * np.arange(len(curve)) / len(curve)
        c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
        normals, binormals = c * normals + s * binormals, -s * normals + c * binormals
    return normals, binormals


def tube(curve: np.ndarray, radius: np.ndarray, sides: int = 32,
         closed: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A tube of per-point radius (M,) along a curve (M, 3); open tubes get end caps."""
    normals, binormals = curve_frames(curve, closed)
    angle = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = (np.cos(angle)[None, :, None] * normals[:, None] +
            np.sin(angle)[None, :, None] * binormals[:, None])
    rings = curve[:, None] + radius[:, None, None] * ring
    return grid_mesh(rings, wrap_rows=closed, caps=not closed)


def revolve(profile: np.ndarray, segments: int = 128,
            modulation=None) -> tuple[np.ndarray, np.ndarray]:
    """Surface of revolution about z of a profile (M, 2) of (radius, z), capped at both ends.

    modulation: optional f(theta (M, S), s (M, S)) -> radius factor, s in [0, 1] along the
    profile, for flutes and reliefs that break the rotational symmetry.
    """
    theta = np.linspace(0, 2 * np.pi, segments, endpoint=False)[None, :]
    s = np.linspace(0, 1, len(profile))[:, None]
    r = profile[:, :1] * (modulation(theta + 0 * s, s + 0 * theta) if modulation else 1.0)
    z = np.broadcast_to(profile[:, 1:2], r.shape)
    rings = np.stack([r * np.cos(theta), r * np.sin(theta), z], -1)
    return grid_mesh(rings, wrap_rows=False, caps=True)


def merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate (vertices, faces) parts into one mesh; overlapping parts stay overlapping
    (a ray caster sees the outer hull, so no boolean union is needed)."""
    vertices, faces, offset = [], [], 0
    for v, f in parts:
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
    return np.concatenate(vertices), np.concatenate(faces)


def normalise(vertices: np.ndarray, radius: float) -> np.ndarray:
    """Centre the bounding box at the origin and scale the farthest vertex to `radius`."""
    centre = (vertices.min(0) + vertices.max(0)) / 2
    v = vertices - centre
    return v * (radius / np.linalg.norm(v, axis=1).max())
