"""In-memory scans: one view, a flow field, a pair scene. Arrays only, no file formats."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scanalign.geometry.camera import vertex_map


@dataclass
class View:
    """One RGB-D view.

    image: (H, W) uint8 gray; depth: (H, W) float32 range, 0 = no data;
    normals: (H, W, 3) float32 camera-frame unit vectors, 0 where no data;
    K: (3, 3); R, t: world-to-camera extrinsics (X_cam = R X_world + t) or None;
    light_pos: (3,) world-frame light position or None.
    depth_range: (minDepth, maxDepth) of the file it came from, reused on writing so a
    read-write round trip is byte-exact.
    """

    image: np.ndarray
    depth: np.ndarray
    normals: np.ndarray
    K: np.ndarray
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    light_pos: np.ndarray | None = None
    depth_range: tuple[float, float] | None = None

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: pixels with depth."""
        return self.depth > 0

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape

    @property
    def has_pose(self) -> bool:
        return self.R is not None and self.t is not None

    def vertices(self) -> np.ndarray:
        """(H, W, 3) float32 camera-frame points, 0 where no data."""
        return vertex_map(self.depth, self.K)

    def points(self) -> np.ndarray:
        """(N, 3) float32 camera-frame points of the valid pixels, in row-major order."""
        return self.vertices()[self.mask]


@dataclass
class FlowField:
    """Optical flow from one view to the other.

    flow: (H, W, 2) float32 pixels (x, y), pixel (x, y) of this view goes to
    (x + flow_x, y + flow_y) in the other; valid: (H, W) bool.
    value_range: (minX, maxX, minY, maxY) of the file it came from, reused on writing.
    """

    flow: np.ndarray
    valid: np.ndarray
    value_range: tuple[float, float, float, float] | None = None


@dataclass
class PairScene:
    """A training or evaluation sample: two views and their ground-truth flows.

    flow01/flow10 are sparse (points visible in both views); the dense ones include
    points occluded in the other view.
    """

    view0: View
    view1: View
    flow01: FlowField | None = None
    flow10: FlowField | None = None
    flowdense01: FlowField | None = None
    flowdense10: FlowField | None = None
    extra: dict = field(default_factory=dict)
