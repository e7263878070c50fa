"""Ray casting against one mesh with Open3D's RaycastingScene (Embree, CPU), with
per-vertex values interpolated at the hits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals of a triangle mesh."""
    # Imported here: trimesh (and the networkx it brings) takes 0.3 s to import, and
    # `align` never needs it (the refined pose's reprojection brings its own normals).
    import trimesh

    return np.asarray(trimesh.Trimesh(vertices, faces, process=False).vertex_normals)


@dataclass
class Hits:
    """t: (N,) float32 distance along unit rays, inf on a miss; normals: (N, 3) float32
    interpolated unit vertex normals (not yet oriented), 0 on a miss; face_normals:
    (N, 3) float32 geometric normals of the hit triangles, which tell front from back;
    faces: (n, 3) vertex indices of the triangle each hit ray struck; weights: (n, 3)
    its barycentric weights there (n = number of hits, in ray order)."""

    t: np.ndarray
    normals: np.ndarray
    face_normals: np.ndarray
    faces: np.ndarray
    weights: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.t)

    def interpolate(self, values: np.ndarray) -> np.ndarray:
        """Per-vertex values (V, C) at the hits: (N, C) float32, 0 on a miss."""
        out = np.zeros((len(self.t), values.shape[1]), np.float32)
        out[self.hit] = np.einsum("nk,nkc->nc", self.weights, values[self.faces])
        return out


class MeshCaster:
    """A mesh in its own frame, ready for primary, shadow and visibility rays.

    vertices: (V, 3) metres; faces: (F, 3); normals: (V, 3) vertex normals to
    interpolate (default: the mesh's own). nthreads: Embree threads (0 = all cores).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, nthreads: int = 0,
                 normals: np.ndarray | None = None):
        self.nthreads = nthreads
        self.faces = np.asarray(faces, np.int64)
        if normals is None:
            normals = vertex_normals(vertices, faces)
        self.vertex_normals = np.asarray(normals, np.float32)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                                 o3d.core.Tensor(np.asarray(faces, np.uint32)))

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> Hits:
        """First hits of rays (N, 3) origins and unit directions."""
        rays = np.concatenate([np.broadcast_to(origins, dirs.shape), dirs], 1).astype(np.float32)
        result = self.scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.nthreads)
        t = result["t_hit"].numpy()
        hit = np.isfinite(t)
        ids = result["primitive_ids"].numpy()[hit].astype(np.int64)
        u, v = result["primitive_uvs"].numpy()[hit].T
        # Embree's barycentrics: p = (1 - u - v) a + u b + v c
        weights = np.stack([1 - u - v, u, v], axis=1).astype(np.float32)
        hits = Hits(t=t, normals=np.zeros(dirs.shape, np.float32),
                    face_normals=result["primitive_normals"].numpy(),
                    faces=self.faces[ids], weights=weights)
        n = hits.interpolate(self.vertex_normals)[hit]
        hits.normals[hit] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        return hits

    def blocked(self, origins: np.ndarray, targets: np.ndarray, near: float = 0.0,
                far: float = 1.0) -> np.ndarray:
        """(N,) bool: the segment origin + s (target - origin), s in (near, far), hits
        the mesh. origins: (3,) or (N, 3); targets: (N, 3)."""
        origins = np.broadcast_to(origins, targets.shape)
        rays = np.concatenate([origins, targets - origins], 1).astype(np.float32)
        result = self.scene.test_occlusions(o3d.core.Tensor(rays), tnear=near, tfar=far,
                                            nthreads=self.nthreads)
        return result.numpy().astype(bool)
