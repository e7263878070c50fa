"""A picture to judge an alignment at a glance: the views before and after, per-view colours,
seen from the front, the side and above; rendered on the CPU by z-buffered point splats."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from scanalign.fuse import view_palette
from scanalign.geometry.transforms import apply
from scanalign.scan import View

_MAX_POINTS = 40_000  # per row, over all views: enough to cover a panel with splats
_TITLE_HEIGHT = 24


def preview_image(views: Sequence[View], T_world_before: Mapping[int, np.ndarray],
                  T_world_after: Mapping[int, np.ndarray], panel: int = 320) -> np.ndarray:
    """(H, W, 3) uint8 R, G, B: a row "before" and a row "after", three directions each.

    T_world_before / T_world_after: view id -> (4, 4) T_world_from_view; views without
    a pose are left out of that row. The directions come from the first posed view of
    the "after" row: along its camera axis, 90 degrees round its up axis (camera -y),
    and from above.
    """
    reference = T_world_after[min(T_world_after)]
    directions = _directions(reference)
    rows = []
    for label, poses in (("before", T_world_before), ("after", T_world_after)):
        points, normals, ids = _world_points(views, poses)
        centre, radius = _framing(points)
        rows.append(np.concatenate([
            _titled(_render(points, normals, view_palette(ids), R, centre, radius, panel),
                    f"{label}: {name}")
            for name, R in directions], axis=1))
    legend = _legend(sorted(T_world_before.keys() | T_world_after.keys()), set(T_world_after),
                     rows[0].shape[1])
    return np.concatenate([*rows, legend], axis=0)


def _directions(T_world_from_ref: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """(name, R_panel_from_world) for front, side and top views around the reference camera."""
    R = T_world_from_ref[:3, :3]
    forward, down = R[:, 2], R[:, 1]
    side = np.cross(down, forward)
    return [("front", _look(forward, down)), ("side", _look(side, down)),
            ("top", _look(down, -forward))]


def _look(forward: np.ndarray, down: np.ndarray) -> np.ndarray:
    """Rows x (right), y (down), z (forward) of an orthographic panel camera."""
    z = forward / np.linalg.norm(forward)
    y = down - z * (down @ z)
    y /= np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z])


def _world_points(views: Sequence[View], poses: Mapping[int, np.ndarray]):
    """Subsampled world points, normals and view ids of the posed views."""
    points, normals, ids = [], [], []
    total = sum(int(views[k].mask.sum()) for k in poses)
    step = max(1, -(-total // _MAX_POINTS))
    for k, T in sorted(poses.items()):
        view = views[k]
        points.append(apply(T, view.points()[::step].astype(np.float64)))
        normals.append(view.normals[view.mask][::step] @ T[:3, :3].T)
        ids.append(np.full(len(points[-1]), k))
    return np.concatenate(points), np.concatenate(normals), np.concatenate(ids)


def _framing(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (median) and radius (98th percentile distance, with a margin) of a cloud."""
    centre = np.median(points, axis=0)
    radius = float(np.percentile(np.linalg.norm(points - centre, axis=1), 98)) * 1.15
    return centre, max(radius, 1e-9)


def _render(points, normals, colors, R_panel_from_world, centre, radius, size) -> np.ndarray:
    """Orthographic z-buffered splats (3x3 pixels), Lambert-shaded by the normal; (S, S, 3)."""
    local = (points - centre) @ R_panel_from_world.T
    shade = 0.35 + 0.65 * np.abs(normals @ R_panel_from_world[2])
    rgb = np.clip(colors * shade[:, None] * 255, 0, 255).astype(np.uint8)
    scale = (size / 2 - 2) / radius
    u = np.rint(local[:, 0] * scale + size / 2).astype(np.int64)
    v = np.rint(local[:, 1] * scale + size / 2).astype(np.int64)
    offsets = np.array([(du, dv) for du in (-1, 0, 1) for dv in (-1, 0, 1)])
    us = (u[None] + offsets[:, :1]).ravel()
    vs = (v[None] + offsets[:, 1:]).ravel()
    depth = np.tile(local[:, 2], len(offsets))
    source = np.tile(np.arange(len(points)), len(offsets))
    ok = (us >= 0) & (us < size) & (vs >= 0) & (vs < size)
    pixel, depth, source = (vs * size + us)[ok], depth[ok], source[ok]
    # z-buffer: per pixel, the nearest splat (smallest depth along the panel's axis).
    order = np.lexsort((depth, pixel))
    first = order[np.r_[True, np.diff(pixel[order]) != 0]]
    image = np.full((size * size, 3), 255, np.uint8)
    image[pixel[first]] = rgb[source[first]]
    return image.reshape(size, size, 3)


def _titled(image: np.ndarray, title: str) -> np.ndarray:
    """The panel with a title strip above it and a thin grey frame."""
    strip = np.full((_TITLE_HEIGHT, image.shape[1], 3), 255, np.uint8)
    cv2.putText(strip, title, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    panel = np.concatenate([strip, image], axis=0)
    cv2.rectangle(panel, (0, 0), (panel.shape[1] - 1, panel.shape[0] - 1), (200, 200, 200), 1)
    return panel


def _legend(view_ids: list[int], aligned: set[int], width: int) -> np.ndarray:
    """A strip naming each view's colour; a view left out of the "after" row is marked
    "not aligned" (it is still in the "before" row). Views that do not fit are counted."""
    strip = np.full((_TITLE_HEIGHT, width, 3), 255, np.uint8)
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.45
    x = 6
    for i, (k, color) in enumerate(zip(view_ids, view_palette(np.array(view_ids)), strict=True)):
        label = f"view {k}" + ("" if k in aligned else " not aligned")
        label_width = cv2.getTextSize(label, font, scale, 1)[0][0]
        if x + 16 + label_width > width - 60:
            cv2.putText(strip, f"+{len(view_ids) - i} more", (x, 17), font, scale, (0, 0, 0), 1,
                        cv2.LINE_AA)
            break
        rgb = tuple(int(c * 255) for c in color)
        cv2.rectangle(strip, (x, 6), (x + 12, 18), rgb, -1)
        text_color = (0, 0, 0) if k in aligned else (200, 0, 0)
        cv2.putText(strip, label, (x + 16, 17), font, scale, text_color, 1, cv2.LINE_AA)
        x += 16 + label_width + 14
    return strip
