"""Isolate the scanned object in real scans: keep a window of camera distances, drop the
table it stands on.

A real recording sees the room as well as the object. The room stands still with the
camera while the object turns, so its points pull every registration towards "no
motion", and the network's crop (the box round the valid pixels) becomes the whole
image. Synthetic sequences have depth on the object only and need neither step.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from scanalign.register.cloud import grid_spacing
from scanalign.scan import View

PLANE_ITERATIONS = 300
"""Planes drawn from point triplets; a table seen in a quarter of the points is hit by
an all-inlier triplet in 300 draws with probability 1 - (1 - 0.25^3)^300 = 0.99."""
PLANE_SAMPLE = 5000
"""Points each drawn plane is scored on (all points for the chosen one)."""


@dataclass(frozen=True)
class Isolation:
    """What to keep of each view.

    near, far: camera z distance window (scene units: metres for RGB-D recordings), None
    for no bound; remove_plane: also remove the largest plane (a table or turntable top)
    and everything beyond it as seen from the camera (the floor past its edge), when it
    holds at least min_plane_fraction of the view's points; plane_spacings: a point lies
    on the plane within this many point spacings (grid_spacing); seed: of the plane's
    RANSAC (the same seed gives the same cut).
    """

    near: float | None = None
    far: float | None = None
    remove_plane: bool = False
    min_plane_fraction: float = 0.1
    plane_spacings: float = 3.0
    seed: int = 0

    def __post_init__(self):
        for name in ("near", "far"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} {value}: must be a distance of 0 or more")
        if self.near is not None and self.far is not None and self.near >= self.far:
            raise ValueError(f"near {self.near} must be below far {self.far}")

    @property
    def active(self) -> bool:
        return self.near is not None or self.far is not None or self.remove_plane


def isolate_views(views: Sequence[View], isolation: Isolation) -> list[View]:
    """Each view with the pixels outside the object set to no data (depth and normals 0)."""
    if not isolation.active:
        return list(views)
    return [isolate_view(view, isolation) for view in views]


def isolate_view(view: View, isolation: Isolation) -> View:
    """The view with depth and normals zeroed outside the distance window and, with
    `remove_plane`, on and beyond its largest plane."""
    vertices = view.vertices()
    keep = view.mask.copy()
    z = vertices[..., 2]
    if isolation.near is not None:
        keep &= z >= isolation.near
    if isolation.far is not None:
        keep &= z <= isolation.far
    if isolation.remove_plane and keep.sum() >= 3:
        threshold = isolation.plane_spacings * grid_spacing(vertices, keep)
        rng = np.random.default_rng(isolation.seed)
        cut = plane_cut(vertices[keep].astype(np.float64), threshold, rng,
                        isolation.min_plane_fraction)
        keep[keep] = ~cut
    return dataclasses.replace(view, depth=np.where(keep, view.depth, 0).astype(np.float32),
                               normals=np.where(keep[..., None], view.normals, 0).astype(np.float32))


def plane_cut(points: np.ndarray, threshold: float, rng: np.random.Generator,
              min_fraction: float) -> np.ndarray:
    """(N,) bool: the points (N, 3) (camera frame) on the largest plane, within
    `threshold`, or on its far side from the camera (origin); all False when that plane
    holds fewer than min_fraction of the points."""
    plane = largest_plane(points, threshold, rng)
    if plane is None:
        return np.zeros(len(points), bool)
    normal, offset = plane
    signed = points @ normal + offset
    on = np.abs(signed) <= threshold
    if on.mean() < min_fraction:
        return np.zeros(len(points), bool)
    # The camera (origin) is at signed distance `offset`: beyond means the other sign.
    beyond = np.sign(signed) == -np.sign(offset)
    return on | beyond


def largest_plane(points: np.ndarray, threshold: float,
                  rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
    """(unit normal (3,), offset) of the supporting plane n.x + offset = 0 of points (N, 3)
    (camera frame): the plane drawn from point triplets (RANSAC) with the most points
    within `threshold` less the points beyond it as seen from the camera, then fitted
    by least squares to its inliers, twice. A table has the object on the camera's side;
    a slice through a rounded object that holds as many points has half the object
    behind it. None for fewer than 3 points or no non-degenerate triplet."""
    if len(points) < 3:
        return None
    triplets = points[rng.integers(0, len(points), size=(PLANE_ITERATIONS, 3))]
    normals = np.cross(triplets[:, 1] - triplets[:, 0], triplets[:, 2] - triplets[:, 0])
    lengths = np.linalg.norm(normals, axis=1)
    good = lengths > 1e-12 * max(1.0, float(np.abs(points).max()) ** 2)
    if not good.any():
        return None
    normals = normals[good] / lengths[good, None]
    offsets = -np.einsum("ij,ij->i", normals, triplets[good, 0])
    sample = points[rng.choice(len(points), min(len(points), PLANE_SAMPLE), replace=False)]
    signed = sample @ normals.T + offsets  # (S, M)
    on = np.abs(signed) <= threshold
    beyond = ~on & (np.sign(signed) == -np.sign(offsets))
    best = int(np.argmax(on.sum(axis=0) - beyond.sum(axis=0)))
    normal, offset = normals[best], float(offsets[best])
    for _ in range(2):
        inliers = points[np.abs(points @ normal + offset) <= threshold]
        if len(inliers) < 3:
            break
        centre = inliers.mean(axis=0)
        # The direction of least spread of the inliers is the plane's normal.
        normal = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
        offset = -float(normal @ centre)
    return normal, offset
