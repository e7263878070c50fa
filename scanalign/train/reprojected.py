"""Reprojected training pairs: the input the refined pose's passes see (reproject.py).

A pair scene (view 0, view 1, T_1_from_0) becomes (view 0, view 1 reprojected into
camera 0 at a pose that is off by a small random residual): the network then learns to
read that residual, the near-identity motion between a view and another view's
surface rendered from almost the same camera, holes and all. The shipped pairs never
show it: their steps are 10 to 100 degrees. View 0 is cut to the reprojection's
support with probability CUT_PROBABILITY, as in the refinement's later passes.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scanalign.geometry.transforms import apply, axis_angle_to_matrix, invert, make_transform, relative_pose
from scanalign.reproject import pixels_needed, reproject_view, restrict_to
from scanalign.scan import FlowField, PairScene, View

MAX_RESIDUAL_DEG = 20.0
"""Largest residual rotation: about the error of the network's first pose on a
45-degree step that ICP cannot mend alone (the refinement's first pass starts there)."""
MAX_RESIDUAL_SHIFT = 0.1
"""Largest residual translation, as a fraction of view 0's object radius."""
CUT_PROBABILITY = 2 / 3
"""Share of samples with view 0 cut to the reprojection: two of the refinement's three
passes cut when runs t and u were trained (three of four since; kept so that their
commands still reproduce them)."""
DEPTH_TOLERANCE = 0.01
"""A point counts as seen by the other view when its range there is within this
fraction of the range the other view measured at its pixel."""


def random_residual(view0: View, rng: np.random.Generator) -> np.ndarray:
    """(4, 4) T_seen_from_0: a rotation of up to MAX_RESIDUAL_DEG about a random axis
    through view 0's object centroid, then a shift of up to MAX_RESIDUAL_SHIFT radii."""
    points = view0.points().astype(np.float64)
    centroid = points.mean(axis=0)
    radius = float(np.median(np.linalg.norm(points - centroid, axis=1)))
    axis = rng.normal(size=3)
    R = axis_angle_to_matrix(axis / np.linalg.norm(axis), np.deg2rad(rng.uniform(0, MAX_RESIDUAL_DEG)))
    direction = rng.normal(size=3)
    shift = direction / np.linalg.norm(direction) * rng.uniform(0, MAX_RESIDUAL_SHIFT) * radius
    return make_transform(R, centroid - R @ centroid + shift)


def rigid_flow(source: View, T_target_from_source: np.ndarray, target: View
               ) -> tuple[FlowField, FlowField]:
    """Sparse and dense flow (H, W, 2) of `source`'s pixels to `target` for a rigid motion
    X_target = T_target_from_source X_source (4, 4), with their validity (H, W).

    Dense: every source pixel with depth that lands in front of the target camera.
    Sparse: those that land inside the target image on a pixel whose measured range
    agrees with theirs to DEPTH_TOLERANCE (not occluded, not in a hole).
    """
    h, w = source.shape
    mask = source.mask
    moved = apply(T_target_from_source, source.points().astype(np.float64))
    front = moved[:, 2] > 1e-9
    uv = (moved @ target.K.T)[:, :2] / np.where(front, moved[:, 2], 1.0)[:, None]
    ys, xs = np.nonzero(mask)
    flow = np.zeros((h, w, 2), np.float32)
    flow[mask] = uv - np.stack([xs, ys], 1)
    th, tw = target.shape
    col, row = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    inside = front & (col >= 0) & (col < tw) & (row >= 0) & (row < th)
    measured = np.zeros(len(moved))
    measured[inside] = target.depth[row[inside], col[inside]]
    ranges = np.linalg.norm(moved, axis=1)
    seen = inside & (measured > 0) & (np.abs(measured - ranges) < DEPTH_TOLERANCE * ranges)
    dense, sparse = np.zeros((h, w), bool), np.zeros((h, w), bool)
    dense[mask], sparse[mask] = front, seen
    return (FlowField(np.where(sparse[..., None], flow, 0), sparse),
            FlowField(np.where(dense[..., None], flow, 0), dense))


def reprojected_pair(pair: PairScene, rng: np.random.Generator, threads: int = 0) -> PairScene:
    """(view 0, possibly cut, and view 1 reprojected at a random residual) with their
    flows and the residual as the pose: the seen view's extrinsics are the residual
    composed onto view 0's. As in the refinement, the reprojection and the cut must keep
    `pixels_needed`: else the pair comes back unchanged (no reprojection) or uncut.
    threads: ray-casting threads (0: all cores)."""
    view0, view1 = pair.view0, pair.view1
    if not view0.mask.any():
        return pair
    residual = random_residual(view0, rng)
    T_true = relative_pose(view0.R, view0.t, view1.R, view1.t)
    # The estimate the refinement would hold: T_est @ residual = T_true.
    T_estimate = T_true @ invert(residual)
    seen = reproject_view(view1, invert(T_estimate), view0.K, view0.shape, threads=threads)
    needed = pixels_needed(view0, view1)
    cut = rng.random() < CUT_PROBABILITY
    if seen.mask.sum() < needed:  # an empty view would give NaN poses in the loss
        return pair
    T_seen_from_world = residual @ make_transform(view0.R, view0.t)
    seen = dataclasses.replace(seen, R=T_seen_from_world[:3, :3], t=T_seen_from_world[:3, 3],
                               light_pos=view1.light_pos)
    if cut and (view0.mask & seen.mask).sum() >= needed:
        view0 = restrict_to(view0, seen.mask)
    flow01, dense01 = rigid_flow(view0, residual, seen)
    flow10, dense10 = rigid_flow(seen, invert(residual), view0)
    return PairScene(view0, seen, flow01, flow10, dense01, dense10, extra=pair.extra)

