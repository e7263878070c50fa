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

import cv2
import numpy as np

from scanalign.register.cloud import grid_spacing
from scanalign.scan import View

PLANE_ITERATIONS = 300
"""Planes drawn from point triplets; a table seen in a quarter of the points is hit by
an all-inlier triplet in 300 draws with probability 1 - (1 - 0.25^3)^300 = 0.99."""
PLANE_SAMPLE = 5000
"""Points each drawn plane is scored on (all points for the chosen one)."""
MAX_PLANES = 3
"""Supporting planes removed at most, one after another: the floor seen past a table's
edge lies beyond the table, which is a support only once the floor is gone."""
MAX_WIDENING = 1.25
"""A support is flat: widening its threshold twofold gains at most this factor of points
(a plane with noise of half the threshold: 1.05). The band where a curved surface
crosses a plane (the rim of an object's visible side, which has nothing beyond it
either) widens with the threshold: 1.37 on the tests' blob at 96x80."""
MAX_BEYOND = 0.25
"""A support has few points beyond it (as seen from the camera): at most this many per
point on it. A slice through a rounded object has about half of it behind."""
NOISE_SIGMAS = 3.5
"""A point lies on the plane within this many of the plane's own noise (std, measured
robustly on the points within twice `plane_spacings` point spacings), or within
`plane_spacings` spacings when that is more, and never beyond twice them (a curved
surface near the plane is no noise): a sensor's noise on a table at 0.9 m is more than
a point spacing, and the points left above a tighter cut stretch the object's crop."""
SPECK_FRACTION = 0.02
"""Kept pieces of the image (8-connected) smaller than this share of the largest piece
are dropped: the few pixels of table or wall a cut leaves would stretch the network's
crop over the whole image."""


@dataclass(frozen=True)
class Isolation:
    """What to keep of each view.

    near, far: camera z distance window (scene units: metres for RGB-D recordings), None
    for no bound; remove_plane: also remove supporting planes (a table or turntable top,
    the floor beyond it: see `support_cut`) and everything beyond them as seen from the
    camera, each holding at least min_plane_fraction of the view's points;
    plane_spacings: a point lies on a plane within this many point spacings
    (grid_spacing) at least; seed: of the planes' RANSAC (the same seed gives the same cut).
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

    @property
    def window(self) -> tuple[float | None, float | None] | None:
        """(near, far), None without a bound."""
        return None if self.near is None and self.far is None else (self.near, self.far)

    @property
    def windowed(self) -> bool:
        return self.window is not None

    def kept_text(self) -> str:
        """Which pixels a view's valid count is of, for messages (' within --depth-range
        and beside the planes --remove-plane removed'; '' when everything is kept)."""
        kept = [what for what, on in ((" within --depth-range", self.windowed),
                                      (" beside the planes --remove-plane removed", self.remove_plane))
                if on]
        return " and".join(kept)

    def window_text(self) -> str:
        """The window as --depth-range takes it ('0.3:0.9', ':5'), '(none)' without one."""
        if self.window is None:
            return "(none)"
        return ":".join("" if x is None else f"{x:g}" for x in self.window)


@dataclass(frozen=True)
class IsolatedView:
    """A view with what lies outside the object set to no data; planes: how many
    supporting planes were removed; windowed_out: pixels the distance window removed."""

    view: View
    planes: int
    windowed_out: int


def isolate_views(views: Sequence[View], isolation: Isolation) -> tuple[list[View], tuple[str, ...]]:
    """(each view with the pixels outside the object set to no data (depth and normals
    0), notes on what did nothing: a window that removed no pixel of any view, views
    where no plane was found)."""
    if not isolation.active:
        return list(views), ()
    isolated = [isolate_view(view, isolation) for view in views]
    notes = []
    if isolation.windowed and not any(i.windowed_out for i in isolated):
        notes.append("--depth-range removed no pixel of any view: is it in the depth's units "
                     "(metres for a recording)?")
    flat = [k for k, i in enumerate(isolated) if isolation.remove_plane and not i.planes]
    if flat:
        notes.append(f"--remove-plane found no plane under the object in view(s) "
                     f"{', '.join(map(str, flat))}")
    return [i.view for i in isolated], tuple(notes)


def isolate_view(view: View, isolation: Isolation) -> IsolatedView:
    """The view with depth and normals zeroed outside the distance window, with
    `remove_plane` on and beyond its supporting planes, and in the specks left apart."""
    vertices = view.vertices()
    z = vertices[..., 2]
    keep = view.mask & np.isfinite(z)
    if isolation.near is not None:
        keep &= z >= isolation.near
    if isolation.far is not None:
        keep &= z <= isolation.far
    windowed_out = int(view.mask.sum() - keep.sum())
    planes = 0
    if isolation.remove_plane and _has_neighbours(keep):
        floor = isolation.plane_spacings * grid_spacing(vertices, keep)
        rng = np.random.default_rng(isolation.seed)
        cut, planes = support_cut(vertices[keep].astype(np.float64), floor, rng,
                                  isolation.min_plane_fraction)
        keep[keep] = ~cut
    keep = _without_specks(keep)
    return IsolatedView(dataclasses.replace(
        view, depth=np.where(keep, view.depth, 0).astype(np.float32),
        normals=np.where(keep[..., None], view.normals, 0).astype(np.float32)), planes, windowed_out)


def _has_neighbours(mask: np.ndarray) -> bool:
    """Two valid pixels side by side somewhere: a point spacing can be measured."""
    return bool((mask[:, 1:] & mask[:, :-1]).any() or (mask[1:] & mask[:-1]).any())


def _without_specks(keep: np.ndarray) -> np.ndarray:
    """(H, W) bool `keep` without its pieces smaller than SPECK_FRACTION of the largest."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(keep.astype(np.uint8), connectivity=8)
    if count <= 2:  # the background and at most one piece
        return keep
    areas = stats[1:, cv2.CC_STAT_AREA]
    kept = np.concatenate([[False], areas >= SPECK_FRACTION * areas.max()])
    return kept[labels]


def support_cut(points: np.ndarray, threshold: float, rng: np.random.Generator,
                min_fraction: float) -> tuple[np.ndarray, int]:
    """((N,) bool: the points (N, 3) (camera frame) on a supporting plane or beyond it
    from the camera (origin), the number of planes removed). One plane after another
    (at most MAX_PLANES): the plane with the most points among those with few points
    beyond it (`support_plane`), while it holds at least min_fraction of all the points
    and is flat (MAX_WIDENING, at `threshold`). A point is on a plane within `threshold` or NOISE_SIGMAS
    of its noise (at most 2 `threshold`)."""
    cut = np.zeros(len(points), bool)
    planes = 0
    for _ in range(MAX_PLANES):
        rest = np.flatnonzero(~cut)
        plane = support_plane(points[rest], threshold, rng)
        if plane is None:
            break
        normal, offset = plane
        signed = points[rest] @ normal + offset
        noise = _robust_std(signed[np.abs(signed) <= 2 * threshold])
        tolerance = min(max(threshold, NOISE_SIGMAS * noise), 2 * threshold)
        on = np.abs(signed) <= tolerance
        flat = np.sum(np.abs(signed) <= 2 * threshold) <= MAX_WIDENING * np.sum(np.abs(signed) <= threshold)
        if on.sum() < min_fraction * len(points) or not flat:
            break
        # A plane through the camera has no far side.
        beyond = (np.sign(signed) == -np.sign(offset)) if abs(offset) > tolerance else on
        cut[rest[on | beyond]] = True
        planes += 1
    return cut, planes


def _robust_std(values: np.ndarray) -> float:
    """1.4826 MAD about the median; 0 for no values."""
    if values.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(values - np.median(values))))


def support_plane(points: np.ndarray, threshold: float,
                  rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
    """(unit normal (3,), offset) of the supporting plane n.x + offset = 0 of points (N, 3)
    (camera frame): of the planes drawn from point triplets (RANSAC), the one with the
    most points within `threshold` among those with at most MAX_BEYOND points beyond
    them (from the camera) per point on them, then fitted by least squares to its
    inliers, twice. A table has the object on the camera's side; a slice through a
    rounded object has half of it behind. None for fewer than 3 points, no
    non-degenerate triplet or no plane with so little beyond it."""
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
    on = (np.abs(signed) <= threshold).sum(axis=0)
    beyond = (~(np.abs(signed) <= threshold) & (np.sign(signed) == -np.sign(offsets))).sum(axis=0)
    support = np.where(beyond <= MAX_BEYOND * on, on, -1)
    best = int(np.argmax(support))
    if support[best] <= 0:
        return None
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
