"""One view on disk (FORMAT.md): image<k>.png, depth<k>.png, normal<k>.png, data<k>.json."""

from __future__ import annotations

import math
import re
from pathlib import Path

import cv2
import numpy as np

from scanalign.errors import InputError
from scanalign.geometry.camera import normal_map, vertex_map
from scanalign.geometry.transforms import is_rotation
from scanalign.io.atomic import write_json
from scanalign.io.files import read_json_object
from scanalign.io.png import read_png, write_png
from scanalign.scan import View

_VIEW_FILE = re.compile(r"^(image|depth|normal|data)(\d+)\.(png|json)$")
RAW_MAX = 65535


def list_view_ids(folder: Path) -> list[int]:
    """View numbers present in `folder` (any of its files), in numeric order."""
    folder = Path(folder)
    ids = set()
    for entry in folder.iterdir():
        match = _VIEW_FILE.match(entry.name)
        if match:
            if len(match.group(2)) > 1 and match.group(2).startswith("0"):
                raise InputError(f"{entry}: view numbers carry no leading zeros "
                                 f"({match.group(1)}{int(match.group(2))}.{match.group(3)})")
            ids.add(int(match.group(2)))
    return sorted(ids)


def read_view_meta(folder: Path, k: int) -> dict:
    """data<k>.json, checked: K (3x3, invertible), minDepth < maxDepth, finite numbers."""
    path = Path(folder) / f"data{k}.json"
    meta = read_json_object(path)
    for key in ("K", "minDepth", "maxDepth"):
        if key not in meta:
            raise InputError(f"{path}: missing key '{key}'")
    K = _matrix(meta, "K", (3, 3), path)
    if abs(np.linalg.det(K)) < 1e-12:
        raise InputError(f"{path}: K is singular")
    check_intrinsics(K, path)
    lo, hi = _number(meta, "minDepth", path), _number(meta, "maxDepth", path)
    if lo >= hi:
        raise InputError(f"{path}: minDepth ({lo}) must be below maxDepth ({hi})")
    if lo < 0:  # raw values would decode to ranges at or behind the camera
        raise InputError(f"{path}: minDepth ({lo}) must not be negative")
    parsed = {"K": K, "minDepth": lo, "maxDepth": hi}
    if "R" in meta or "t" in meta:
        if not ("R" in meta and "t" in meta):
            raise InputError(f"{path}: 'R' and 't' must be given together")
        R = _matrix(meta, "R", (3, 3), path)
        if not is_rotation(R):
            raise InputError(f"{path}: R is not a rotation matrix")
        parsed["R"], parsed["t"] = R, _matrix(meta, "t", (3,), path)
    if "lightPos" in meta:
        parsed["lightPos"] = _matrix(meta, "lightPos", (3,), path)
    for key in ("minFlowX", "maxFlowX", "minFlowY", "maxFlowY"):
        if key in meta:
            parsed[key] = _number(meta, key, path)
    for axis in ("X", "Y"):
        lo, hi = parsed.get(f"minFlow{axis}"), parsed.get(f"maxFlow{axis}")
        if lo is not None and hi is not None and lo >= hi:
            raise InputError(f"{path}: minFlow{axis} ({lo}) must be below maxFlow{axis} ({hi})")
    return parsed


def check_intrinsics(K: np.ndarray, path: Path) -> np.ndarray:
    """K (3, 3) if it is a pinhole intrinsic matrix (last row 0 0 1, positive focal
    lengths), else InputError naming `path`."""
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise InputError(f"{path}: K is not an intrinsic matrix (its last row must be 0 0 1, "
                         f"got {' '.join(f'{v:g}' for v in K[2])})")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{path}: K's focal lengths must be positive, got {K[0, 0]:g} and {K[1, 1]:g}")
    return K


def _number(meta: dict, key: str, path: Path) -> float:
    value = meta[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not _finite(value):
        raise InputError(f"{path}: '{key}' must be a finite number, got {value!r}")
    return float(value)


def _finite(value: int | float) -> bool:
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer beyond any float
        return False


def _matrix(meta: dict, key: str, shape: tuple[int, ...], path: Path) -> np.ndarray:
    try:
        arr = np.asarray(meta[key], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{path}: '{key}' must be numbers of shape {shape}") from None
    if arr.size != int(np.prod(shape)):
        raise InputError(f"{path}: '{key}' must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{path}: '{key}' holds NaN or infinite values")
    return arr.reshape(shape)


def decode_scaled(raw: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """value = raw * (hi - lo) / 65535 + lo, float32."""
    return (raw.astype(np.float64) * ((hi - lo) / RAW_MAX) + lo).astype(np.float32)


def encode_scaled(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Inverse of decode_scaled, rounded to uint16."""
    raw = np.rint((values.astype(np.float64) - lo) * (RAW_MAX / (hi - lo)))
    return np.clip(raw, 0, RAW_MAX).astype(np.uint16)


def encoding_range(values: np.ndarray, margin: float = 0.01) -> tuple[float, float]:
    """A (lo, hi) that covers `values` with a margin, so no value encodes to raw 0."""
    vmin, vmax = float(values.min()), float(values.max())
    pad = max((vmax - vmin) * margin, abs(vmax) * 1e-3, 1e-3)
    return vmin - pad, vmax + pad


def decode_normals(rgb: np.ndarray) -> np.ndarray:
    """n = (2R/255 - 1, 2G/255 - 1, 1 - 2B/255); (H, W, 3) uint8 -> float32."""
    n = rgb.astype(np.float32) * (2.0 / 255.0) - 1.0
    n[..., 2] *= -1.0
    return n


def encode_normals(normals: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Inverse of decode_normals; (0, 0, 0) where `mask` is False."""
    n = normals.astype(np.float64).copy()
    n[..., 2] *= -1.0
    rgb = np.clip(np.rint((n + 1.0) * 127.5), 0, 255).astype(np.uint8)
    rgb[~mask] = 0
    return rgb


def read_view(folder: Path, k: int) -> View:
    """Read view k of `folder`, checking every file and that all maps share one size."""
    folder = Path(folder)
    meta = read_view_meta(folder, k)
    raw_depth = read_png(folder / f"depth{k}.png", np.uint16, 1)
    image = read_png(folder / f"image{k}.png", np.uint8, (1, 3, 4))
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    normal_path = folder / f"normal{k}.png"
    mask = raw_depth != 0
    if not mask.any():
        raise InputError(f"{folder / f'depth{k}.png'}: depth has no valid pixel (all zero)")
    depth = decode_scaled(raw_depth, meta["minDepth"], meta["maxDepth"])
    depth[~mask] = 0.0
    if normal_path.is_file():
        normals = decode_normals(read_png(normal_path, np.uint8, 3))
    else:
        normals = normal_map(vertex_map(depth, meta["K"]), mask)
    for name, arr in ((f"image{k}.png", image), (f"normal{k}.png", normals)):
        if arr.shape[:2] != raw_depth.shape:
            raise InputError(
                f"{folder / name}: size {arr.shape[1]}x{arr.shape[0]} differs from "
                f"depth{k}.png's {raw_depth.shape[1]}x{raw_depth.shape[0]}"
            )
    normals[~mask] = 0.0
    return View(
        image=image, depth=depth, normals=normals, K=meta["K"], R=meta.get("R"),
        t=meta.get("t"), light_pos=meta.get("lightPos"),
        depth_range=(meta["minDepth"], meta["maxDepth"]),
    )


def view_meta(view: View, depth_range: tuple[float, float]) -> dict:
    """The JSON object of data<k>.json for a view (without flow ranges)."""
    meta = {"K": view.K.tolist(), "minDepth": depth_range[0], "maxDepth": depth_range[1]}
    if view.has_pose:
        meta["R"] = np.asarray(view.R).tolist()
        meta["t"] = np.asarray(view.t).reshape(3).tolist()
    if view.light_pos is not None:
        meta["lightPos"] = np.asarray(view.light_pos).reshape(3).tolist()
    return meta


def view_depth_range(view: View) -> tuple[float, float]:
    """The depth encoding range: the view's own if it still covers its data, else a new one."""
    valid = view.depth[view.mask]
    if view.depth_range is not None:
        lo, hi = view.depth_range
        if (encode_scaled(valid, lo, hi) > 0).all() and valid.max() <= hi:
            return view.depth_range
    return encoding_range(valid)


def write_view(folder: Path, k: int, view: View, extra_meta: dict | None = None) -> None:
    """Write view k into `folder` (image, depth, normals, data JSON), each file atomically."""
    folder = Path(folder)
    mask = view.mask
    if not mask.any():
        raise ValueError(f"view {k} has no valid depth")
    lo, hi = view_depth_range(view)
    raw_depth = encode_scaled(view.depth, lo, hi)
    raw_depth[~mask] = 0
    write_png(folder / f"image{k}.png", view.image.astype(np.uint8))
    write_png(folder / f"depth{k}.png", raw_depth)
    write_png(folder / f"normal{k}.png", encode_normals(view.normals, mask))
    meta = view_meta(view, (lo, hi))
    meta.update(extra_meta or {})
    write_json(folder / f"data{k}.json", meta)
