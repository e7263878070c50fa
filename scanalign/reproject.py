"""Re-estimation on a reprojected view: view 1's surface rendered into camera 0 at the
current pose, so that the network sees a small residual motion (the range where it is
accurate) instead of the whole step, and the residual pose is composed onto the pose.

A view's range image becomes a triangle mesh (neighbouring pixels joined unless a
depth edge lies between them), which is ray-cast from the other camera; intensity and
normals are interpolated from the view's own measurements, the background is the
view's own background.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from scanalign.geometry.camera import pixel_rays
from scanalign.geometry.raycast import MeshCaster
from scanalign.geometry.transforms import apply, invert, rotation_angle_deg
from scanalign.scan import View

REFINE_PASSES = 4
"""Re-estimations after the first pose: the first on the whole of view 0, the others on
view 0 cut to the reprojection's support (see `refine_by_reprojection`, where three
passes measured better than two, UCC against UC, and four better than three)."""
CONVERGED_DEG = 0.25
"""A residual rotation below this ends the passes: another would not move the pose."""
MAX_SLOPE = 10.0
"""Neighbouring pixels are joined when their ranges differ by less than this many pixel
footprints (a surface up to about 84 degrees from the view direction)."""
MIN_SEEN_FRACTION = 0.1
"""A reprojection that keeps fewer of the view's pixels says the pose left the view."""

OnePass = Callable[[View, View], np.ndarray]


def range_image_mesh(view: View) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The view's surface as triangles between neighbouring valid pixels.

    Returns vertices (N, 3) float64 camera-frame points of the valid pixels (row-major),
    faces (F, 3) int64 into them, and the pixels' flat indices (N,) into the image.
    """
    mask = view.mask
    index = np.full(mask.shape, -1, np.int64)
    index[mask] = np.arange(int(mask.sum()))
    # Largest range step that is still one surface: MAX_SLOPE footprints of a pixel.
    footprint = 1.0 / float(min(view.K[0, 0], view.K[1, 1]))
    faces = []
    corners = (index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:])
    d = view.depth
    ranges = (d[:-1, :-1], d[:-1, 1:], d[1:, :-1], d[1:, 1:])
    for a, b, c in ((0, 2, 1), (1, 2, 3)):
        tri = np.stack([ranges[a], ranges[b], ranges[c]])
        far = tri.max(axis=0)
        joined = (tri.min(axis=0) > 0) & (far - tri.min(axis=0) < MAX_SLOPE * footprint * far)
        faces.append(np.stack([corners[a][joined], corners[b][joined], corners[c][joined]], 1))
    vertices = view.vertices()[mask].astype(np.float64)
    return vertices, np.concatenate(faces), np.flatnonzero(mask)


def reproject_view(view: View, T_camera_from_view: np.ndarray, K: np.ndarray,
                   shape: tuple[int, int], threads: int = 0) -> View:
    """`view`'s surface as a camera with intrinsics K (3, 3) and image `shape` (H, W)
    would see it, that camera's frame given by X_camera = T_camera_from_view X_view.
    threads: ray-casting threads (0: all cores; a data-loading worker takes 1)."""
    vertices, faces, pixels = range_image_mesh(view)
    R = T_camera_from_view[:3, :3]
    normals = view.normals.reshape(-1, 3)[pixels] @ R.T
    caster = MeshCaster(apply(T_camera_from_view, vertices), faces, nthreads=threads, normals=normals)
    height, width = shape
    hits = caster.cast(np.zeros(3), pixel_rays(K, height, width).reshape(-1, 3))
    hit = hits.hit.reshape(shape)
    intensity = hits.interpolate(view.image.reshape(-1, 1)[pixels].astype(np.float32))
    image = np.where(hit, intensity.reshape(shape), _background(view, shape))
    return View(image=np.clip(np.rint(image), 0, 255).astype(np.uint8),
                depth=np.where(hit, hits.t.reshape(shape), 0).astype(np.float32),
                normals=hits.normals.reshape(height, width, 3), K=np.asarray(K, np.float64))


def _background(view: View, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) float32: the view's background, its median where the object was (and
    everywhere when the other image differs in size); 0 where it has no background."""
    background = view.image[~view.mask]
    level = float(np.median(background)) if background.size else 0.0
    if view.shape != tuple(shape):
        return np.full(shape, level, np.float32)
    return np.where(view.mask, level, view.image).astype(np.float32)


def restrict_to(view: View, keep: np.ndarray) -> View:
    """`view` with depth and normals only where `keep` (H, W) bool is set; its image as is.
    Raises ValueError for a `keep` of another shape."""
    if keep.shape != view.shape:
        raise ValueError(f"keep has shape {keep.shape}, the view {view.shape}")
    return dataclasses.replace(view, depth=np.where(keep, view.depth, 0).astype(np.float32),
                               normals=np.where(keep[..., None], view.normals, 0).astype(np.float32))


def pixels_needed(view0: View, view1: View) -> float:
    """Fewest pixels a reprojection of view 1 into camera 0 (and view 0 cut to it) must
    keep to be worth a pass: MIN_SEEN_FRACTION of view 1's pixel count as camera 0 would
    image the object at the same range."""
    focal_ratio = np.sqrt(np.linalg.det(view0.K[:2, :2]) / np.linalg.det(view1.K[:2, :2]))
    return max(MIN_SEEN_FRACTION * int(view1.mask.sum()) * focal_ratio ** 2, 1.0)


def refine_by_reprojection(view0: View, view1: View, T_1_from_0: np.ndarray,
                           one_pass: OnePass, passes: int = REFINE_PASSES) -> np.ndarray:
    """T_1_from_0 (4, 4) re-estimated `passes` times: view 1 reprojected into camera 0
    at the current pose, one_pass(view0, reprojected) -> the residual T_seen_from_0,
    composed as T <- T @ residual. The first pass sees all of view 0, the later ones
    only its pixels that the reprojection covers (depth and normals; the image stays
    whole, cutting it too is untried). Stops early when the residual is below
    CONVERGED_DEG, or when the reprojection keeps too little of view 1 or the cut too
    little of view 0.

    Why the cut, and why not at first: the part of view 0 that view 1 never saw reads to
    the network as motion (at the true pose, on 8 of the benchmark's 45-degree steps, it
    found residuals of up to 18.6 degrees, and at most 4.3 on the cut view 0, better on 7
    of the 8); but from a start far off, a view 0 cut to the reprojection's silhouette
    looks aligned whatever the pose.
    The network alone within 5 degrees on the benchmark's clean 45 / 72 / 90-degree
    turntable steps (shipped weights), by the passes' kinds (U uncut, C cut): UU 81.2 /
    36 / 20 %, CC 88.8 / 50 / 25, CCC 88.8 / 50 / 30, UCC 87.5 / 54 / 22.5; `align` on
    the benchmark's clean and sensor sets aligned as many views with UCC as with UU
    (170/170 and 132/170), while CC and CCC lost a 90-degree sequence and 3 views of the
    72-degree sensor set. On the refinement weights (`weights_train/refine.safetensors`)
    a fourth pass, UCCC, was chosen on the 400 validation pairs (within 5 degrees 67.0 ->
    69.0 %, median 0.93 -> 0.81 degrees; a fifth: 68.8 %) and confirmed on the clean
    turntable steps: 90.0 / 54 / 25 -> 92.5 / 56 / 27.5 %."""
    T = np.asarray(T_1_from_0, np.float64)
    needed = pixels_needed(view0, view1)
    for k in range(passes):
        seen = reproject_view(view1, invert(T), view0.K, view0.shape)
        if seen.mask.sum() < needed:
            break
        if k == 0:
            residual = one_pass(view0, seen)
        else:
            cut = restrict_to(view0, seen.mask)
            if cut.mask.sum() < needed:  # the reprojection has moved off view 0's object
                break
            residual = one_pass(cut, seen)
        T = T @ residual
        # Rotation alone decides: a residual shift comes with a residual turn here, since
        # the network's poses err mostly in rotation.
        if rotation_angle_deg(residual[:3, :3]) < CONVERGED_DEG:
            break
    return T
