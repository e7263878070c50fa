"""Import of ordinary RGB-D recordings (Open3D / Redwood style folders).

Layout: `color/` (8-bit colour or gray images), `depth/` (16-bit z-depth in millimetres
by default), a PinholeCameraIntrinsic JSON (`intrinsic.json` or `camera_intrinsic.json`)
and an optional Redwood `.log` trajectory of camera-to-world poses (ground truth).
Frames are ordered by their file names' numbers (frame 10 after frame 9, padded or
not); a colour and a depth frame pair by name.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from scanalign.errors import InputError
from scanalign.geometry.camera import normal_map, range_from_zdepth, vertex_map
from scanalign.geometry.transforms import invert, is_rigid
from scanalign.io.files import read_image, read_json, read_text
from scanalign.io.png import read_png
from scanalign.io.sequence import Sequence, read_sequence
from scanalign.io.views import check_intrinsics, list_view_ids
from scanalign.scan import View

if TYPE_CHECKING:
    from scanalign.isolate import Isolation

FRAME_SUFFIXES = {".png", ".jpg", ".jpeg"}
INTRINSIC_NAMES = ("intrinsic.json", "camera_intrinsic.json")
DEFAULT_DEPTH_SCALE = 1000.0
"""Raw depth units per metre of a recording unless told: millimetres, as Redwood and most
RGB-D sensors store depth."""


RECORDING_FOLDERS = ("color", "depth")


def is_rgbd_recording(folder: Path) -> bool:
    return all((Path(folder) / name).is_dir() for name in RECORDING_FOLDERS)


def read_intrinsic(path: Path) -> tuple[np.ndarray, int, int]:
    """Open3D PinholeCameraIntrinsic JSON -> (K (3, 3), width, height).

    Its `intrinsic_matrix` is the 3x3 matrix in column-major order.
    """
    data = read_json(path)
    try:
        K = np.asarray(data["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
        width, height = int(data["width"]), int(data["height"])
    except (KeyError, TypeError, ValueError, OverflowError):
        raise InputError(f"{path}: expected 'width', 'height' and 9 'intrinsic_matrix' values") from None
    if not np.all(np.isfinite(K)) or abs(np.linalg.det(K)) < 1e-12:
        raise InputError(f"{path}: intrinsic matrix is singular or not finite")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) and np.allclose(K[:, 2], [0.0, 0.0, 1.0]):
        raise InputError(f"{path}: intrinsic_matrix is in row-major order; Open3D's is "
                         "column-major (fx 0 0 0 fy 0 cx cy 1)")
    return check_intrinsics(K, path), width, height


def read_trajectory_log(path: Path) -> list[np.ndarray]:
    """Redwood .log: per frame a metadata line (three numbers; writers fill them in
    different ways, so the poses are taken in the order of the file) then 4 rows of a
    camera-to-world 4x4 matrix. InputError names the line (of the file, blank lines
    counted) that is wrong."""
    lines = [(number, line.split()) for number, line in enumerate(read_text(path).splitlines(), 1)
             if line.strip()]
    if len(lines) % 5:
        raise InputError(f"{path}: expected blocks of 5 lines, got {len(lines)} lines")
    poses = []
    for start in range(0, len(lines), 5):
        rows = []
        for number, row in lines[start + 1:start + 5]:
            try:
                values = [float(v) for v in row]
            except ValueError:
                raise InputError(f"{path}: line {number}: non-numeric pose row "
                                 f"{' '.join(row)!r:.40}") from None
            if len(values) != 4 or not np.all(np.isfinite(values)):
                raise InputError(f"{path}: line {number}: expected 4 finite numbers, got {len(values)}")
            rows.append(values)
        T = np.array(rows)
        if not is_rigid(T):
            raise InputError(f"{path}: pose {len(poses)} (line {lines[start + 1][0]}) is not a rigid "
                             "transform (rotation and translation)")
        poses.append(T)
    return poses


def _frames(folder: Path) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in FRAME_SUFFIXES and p.is_file()),
                  key=_frame_order)


def _frame_order(path: Path) -> list:
    """Sort key of a frame file: its name with every run of digits compared as a number
    ('2.png' before '10.png', as '000002.png' before '000010.png')."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def depth_frames(folder: Path) -> list[Path]:
    """The depth images of a recording, in frame order (the order of its views)."""
    return _frames(Path(folder) / "depth")


def scan_depth_files(folder: Path, sequence: Sequence) -> list[Path]:
    """The depth file of each view of `sequence` as read_scans read it from `folder`."""
    if is_rgbd_recording(folder):
        return depth_frames(folder)
    return [Path(folder) / f"depth{k}.png" for k in sequence.view_ids]


def read_rgbd_recording(folder: Path, depth_scale: float = DEFAULT_DEPTH_SCALE) -> list[View]:
    """Convert a recording into views: range depth (metres), vertex and normal maps.

    depth_scale: raw depth units per metre (1000 for millimetres).
    """
    folder = Path(folder)
    intrinsic = next((folder / n for n in INTRINSIC_NAMES if (folder / n).is_file()), None)
    if intrinsic is None:
        raise InputError(f"{folder}: no {' or '.join(INTRINSIC_NAMES)} camera intrinsic file")
    K, width, height = read_intrinsic(intrinsic)
    colors, depths = _frames(folder / "color"), depth_frames(folder)
    if not depths:
        raise InputError(f"{folder / 'depth'}: holds no depth images")
    if len(colors) != len(depths):
        lonely = _unpaired(colors, depths) or _unpaired(depths, colors)
        raise InputError(f"{folder}: {len(colors)} colour images but {len(depths)} depth images"
                         + (f"; {lonely} has no partner" if lonely else ""))
    for color, depth in zip(colors, depths):
        if color.stem != depth.stem:  # a frame missing on one side shifts every later pair
            raise InputError(f"{color}: paired with {depth}, whose name differs (colour and "
                             "depth frames must carry the same names)")
    logs = sorted(folder.glob("*.log"))
    if len(logs) > 1:
        raise InputError(f"{folder}: holds {len(logs)} trajectory .log files "
                         f"({', '.join(p.name for p in logs)}); which is the ground truth? Keep one")
    poses = read_trajectory_log(logs[0]) if logs else None
    if poses is not None and len(poses) != len(depths):
        raise InputError(f"{logs[0]}: {len(poses)} poses for {len(depths)} frames")
    views = []
    for i, (color_path, depth_path) in enumerate(zip(colors, depths)):
        views.append(_read_frame(color_path, depth_path, K, (width, height), depth_scale,
                                 None if poses is None else poses[i]))
    return views


def _unpaired(frames: list[Path], others: list[Path]) -> Path | None:
    """The first of `frames` with no frame of its name among `others`."""
    names = {p.stem for p in others}
    return next((p for p in frames if p.stem not in names), None)


def read_scans(folder: Path, depth_scale: float = DEFAULT_DEPTH_SCALE,
               isolation: Isolation | None = None) -> Sequence:
    """A sequence folder, or an RGB-D recording as a Sequence (views numbered 0.. in frame
    order, no mesh; depth_scale: its raw depth units per metre); isolation: what of each
    view to keep (the object without the room), None for everything."""
    if not is_rgbd_recording(folder):
        _check_not_half_a_recording(Path(folder))
        sequence = read_sequence(folder)
    else:
        views = read_rgbd_recording(folder, depth_scale)
        sequence = Sequence(views, list(range(len(views))), Path(folder), None)
    if isolation is None or not isolation.active:
        return sequence
    from scanalign.isolate import isolate_views  # Open3D: loaded only when asked for

    views, notes = isolate_views(sequence.views, isolation)
    return dataclasses.replace(sequence, views=views, notes=sequence.notes + notes)


def _check_not_half_a_recording(folder: Path) -> None:
    """InputError for a folder without views that holds one of a recording's two frame
    folders: it says which is missing, not that image<k>.png are."""
    half = [name for name in RECORDING_FOLDERS if (folder / name).is_dir()]
    if half and not list_view_ids(folder):
        missing = next(name for name in RECORDING_FOLDERS if name not in half)
        raise InputError(f"{folder}: has {half[0]}/ but no {missing}/: an RGB-D recording needs "
                         "both (and a camera intrinsic JSON)")


def _read_frame(color_path, depth_path, K, size, depth_scale, T_world_from_cam) -> View:
    raw = read_png(depth_path, np.uint16, 1)
    if (raw.shape[1], raw.shape[0]) != size:
        raise InputError(f"{depth_path}: size {raw.shape[1]}x{raw.shape[0]} differs from the "
                         f"intrinsic's {size[0]}x{size[1]}")
    if not (raw > 0).any():
        raise InputError(f"{depth_path}: depth has no valid pixel (all zero)")
    color = read_image(color_path, cv2.IMREAD_GRAYSCALE)
    if color is None:
        raise InputError(f"{color_path}: not a readable image")
    if color.shape != raw.shape:
        raise InputError(f"{color_path}: size differs from {depth_path.name}")
    depth = range_from_zdepth(raw.astype(np.float32) / depth_scale, K)
    mask = raw > 0
    normals = normal_map(vertex_map(depth, K), mask)
    R = t = None
    if T_world_from_cam is not None:
        T_cam_from_world = invert(T_world_from_cam)
        R, t = T_cam_from_world[:3, :3], T_cam_from_world[:3, 3]
    return View(image=color, depth=depth, normals=normals, K=K, R=R, t=t)
