"""Pre- and post-processing around the network (paper section "Pre- and Post-Processing").

- Unit-cube normalisation: each view's vertices centred at its own centroid, one joint
  scale s so 90 % of both clouds fall in [-0.45, 0.45]^3 (METHOD.md's corrected form),
  and the inverse mapping of a pose found in normalised space back to raw coordinates.
- Object crop: both views cropped to one box around the union of their masks and resized
  to the network resolution, and the flow found there mapped back to full-res pixels.
- Working resolution: views far larger than the network's input decimated by an integer
  factor that keeps each object crop at least at the network resolution, for the work
  (reprojection) that would otherwise run at the full resolution for nothing.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from scanalign.geometry.transforms import make_transform
from scanalign.scan import View

CUBE_HALF_EXTENT = 0.45
CUBE_QUANTILE = 90.0


@dataclass(frozen=True)
class Normalisation:
    """X_norm = scale * (X - centroid_k) for view k. centroid0/1: (3,), scale: float."""

    centroid0: np.ndarray
    centroid1: np.ndarray
    scale: float

    def pose_to_raw(self, T_norm_1_from_0: np.ndarray) -> np.ndarray:
        """(R~, t~) in normalised space -> raw: R = R~, t = t~ / s + mu1 - R~ mu0."""
        R = T_norm_1_from_0[:3, :3]
        t = T_norm_1_from_0[:3, 3] / self.scale + self.centroid1 - R @ self.centroid0
        return make_transform(R, t)

    def pose_to_normalised(self, T_1_from_0: np.ndarray) -> np.ndarray:
        """Inverse of `pose_to_raw`: t~ = s (t - mu1 + R mu0)."""
        R = T_1_from_0[:3, :3]
        t = self.scale * (T_1_from_0[:3, 3] - self.centroid1 + R @ self.centroid0)
        return make_transform(R, t)


def unit_cube_normalisation(points0: np.ndarray, points1: np.ndarray) -> Normalisation:
    """Fit the normalisation to two clouds (N, 3) and (M, 3) of raw camera-frame points."""
    mu0, mu1 = points0.mean(axis=0), points1.mean(axis=0)
    extent = np.concatenate([np.abs(points0 - mu0).max(axis=1), np.abs(points1 - mu1).max(axis=1)])
    radius = float(np.percentile(extent, CUBE_QUANTILE))
    return Normalisation(mu0, mu1, CUBE_HALF_EXTENT / max(radius, 1e-12))


@dataclass(frozen=True)
class Crop:
    """A box (x0, y0, width, height) in full-res pixels resized to (out_width, out_height).

    Network pixel p_net = (p_full - (x0, y0)) * (sx, sy), the same box for both views, so
    a flow maps back by dividing by (sx, sy).
    """

    x0: float
    y0: float
    width: float
    height: float
    out_width: int
    out_height: int

    @property
    def scale(self) -> tuple[float, float]:
        return self.out_width / self.width, self.out_height / self.height

    def affine(self) -> np.ndarray:
        """(2, 3) full-res -> network pixel affine for cv2.warpAffine."""
        sx, sy = self.scale
        # Pixel centres at integer coordinates map onto pixel centres: p_net = (p + .5) s - .5.
        return np.array([[sx, 0, (0.5 - self.x0) * sx - 0.5], [0, sy, (0.5 - self.y0) * sy - 0.5]])


def object_crop(masks: list[np.ndarray], out_size: tuple[int, int], margin: float = 0.08) -> Crop:
    """One box around the union of the masks (H, W), grown by `margin` of its size and to the
    aspect ratio of out_size = (width, height)."""
    union = np.logical_or.reduce(masks)
    ys, xs = np.nonzero(union)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    w, h = (x1 - x0) * (1 + 2 * margin), (y1 - y0) * (1 + 2 * margin)
    aspect = out_size[0] / out_size[1]
    w, h = max(w, h * aspect), max(h, w / aspect)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return Crop(cx - w / 2, cy - h / 2, w, h, out_size[0], out_size[1])


def resize_map(values: np.ndarray, crop: Crop, smooth: bool) -> np.ndarray:
    """Resample a (H, W) or (H, W, C) map into the crop.

    smooth=True (images): area/linear filtering. smooth=False (depth, normals, vertices,
    masks): nearest neighbour, so values of the object and of empty pixels never mix.
    """
    interp = cv2.INTER_LINEAR if smooth else cv2.INTER_NEAREST
    return cv2.warpAffine(values, crop.affine(), (crop.out_width, crop.out_height), flags=interp,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def flow_to_full(flow_net: np.ndarray, crop: Crop, full_shape: tuple[int, int]) -> np.ndarray:
    """Map a network-resolution flow (h, w, 2) to full-res pixels (H, W, 2).

    The flow is sampled bilinearly at each full-res pixel's network position and divided
    by the crop's scale; pixels outside the crop get 0.
    """
    sx, sy = crop.scale
    # WARP_INVERSE_MAP: each full-res pixel x reads the network map at affine(x).
    flow = cv2.warpAffine(flow_net.astype(np.float32), crop.affine(), (full_shape[1], full_shape[0]),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return flow / np.array([sx, sy], dtype=np.float32)


def flow_to_network(flow_full: np.ndarray, valid: np.ndarray, crop: Crop):
    """Map a full-res flow (H, W, 2) with validity (H, W) into the crop (nearest).

    Returns (flow (h, w, 2) in network pixels, valid (h, w) bool).
    """
    sx, sy = crop.scale
    flow = resize_map(flow_full.astype(np.float32), crop, smooth=False) * np.array([sx, sy],
                                                                                   np.float32)
    ok = resize_map(valid.astype(np.uint8), crop, smooth=False) > 0
    flow[~ok] = 0
    return flow, ok


@dataclass
class NetworkPair:
    """Both views at the network resolution, normalised; what the network consumes.

    image: (2, 1, h, w) float32 in [0, 1]; normals, vertices: (2, 3, h, w) float32
    (vertices in the unit cube); mask: (2, 1, h, w) float32 {0, 1}.
    """

    image: np.ndarray
    normals: np.ndarray
    vertices: np.ndarray
    mask: np.ndarray
    crop: Crop
    normalisation: Normalisation


def prepare_pair(view0: View, view1: View, out_size: tuple[int, int],
                 crop: Crop | None = None) -> NetworkPair:
    """Crop, resize and normalise two views for the network. out_size = (width, height)."""
    if crop is None:
        crop = object_crop([view0.mask, view1.mask], out_size)
    norm = unit_cube_normalisation(view0.points(), view1.points())
    images, normals, vertices, masks = [], [], [], []
    for view, centroid in ((view0, norm.centroid0), (view1, norm.centroid1)):
        mask = resize_map(view.mask.astype(np.uint8), crop, smooth=False) > 0
        verts = resize_map(view.vertices(), crop, smooth=False)
        verts = np.where(mask[..., None], (verts - centroid) * norm.scale, 0)
        nrm = np.where(mask[..., None], resize_map(view.normals, crop, smooth=False), 0)
        images.append(resize_map(view.image, crop, smooth=True)[None].astype(np.float32) / 255)
        normals.append(nrm.transpose(2, 0, 1))
        vertices.append(verts.transpose(2, 0, 1))
        masks.append(mask[None].astype(np.float32))
    return NetworkPair(np.stack(images), np.stack(normals).astype(np.float32),
                       np.stack(vertices).astype(np.float32), np.stack(masks), crop, norm)


def reduction_factor(views: list[View], out_size: tuple[int, int]) -> int:
    """The largest integer factor the views can be decimated by with each one's object
    crop still at least out_size = (width, height) pixels, to within a pixel of the
    coarser grid: 1 when a crop is smaller. (The refined pose's later passes crop to the
    reprojection's support, which can be smaller than a view's object, so their crops
    may fall below out_size; the benchmark's 640x480 sets aligned the same views.)"""
    factors = []
    for view in views:
        if not view.mask.any():
            return 1
        crop = object_crop([view.mask], out_size)
        factors.append(min(crop.width / out_size[0], crop.height / out_size[1]))
    return max(1, int(min(factors)))


def decimated(view: View, factor: int) -> View:
    """Every `factor`-th pixel of every row and column of the view's image, depth and
    normals (no averaging: depths across an edge would mix into points on neither
    surface), with the intrinsics of that grid: pixel (u, v) is old pixel
    (factor u, factor v), so fx, fy, cx, cy scale by 1 / factor. Extrinsics are kept;
    factor 1 returns the view itself. Raises ValueError for a factor below 1."""
    if factor < 1:
        raise ValueError(f"decimation factor must be at least 1, got {factor}")
    if factor == 1:
        return view
    K = np.asarray(view.K, np.float64).copy()
    K[:2] /= factor
    return dataclasses.replace(
        view, image=np.ascontiguousarray(view.image[::factor, ::factor]),
        depth=np.ascontiguousarray(view.depth[::factor, ::factor]),
        normals=np.ascontiguousarray(view.normals[::factor, ::factor]), K=K)
