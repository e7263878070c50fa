"""What a path holds: a view folder / sequence, a pair scene, a dataset or an RGB-D recording."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from scanalign.errors import InputError
from scanalign.io.dataset import SPLITS, is_dataset, list_scenes, read_manifest
from scanalign.io.pairs import read_pair
from scanalign.io.pointcloud import read_mesh
from scanalign.io.rgbd import DEFAULT_DEPTH_SCALE, is_rgbd_recording, read_scans
from scanalign.scan import View

if TYPE_CHECKING:
    from scanalign.isolate import Isolation


@dataclass
class ViewSummary:
    view_id: int
    width: int
    height: int
    valid_pixels: int
    depth_min: float
    depth_max: float
    has_pose: bool
    normals: Literal["file", "depth"]
    """Where the normals come from: "file" (normal<k>.png) or "depth" (computed from
    the vertex map, as for a view without its normal file or an RGB-D recording)."""


@dataclass
class PathSummary:
    """kind: 'sequence', 'pair', 'dataset' or 'rgbd'."""

    path: Path
    kind: str
    views: list[ViewSummary] = field(default_factory=list)
    has_flow: bool = False
    has_dense_flow: bool = False
    has_mesh: bool = False
    scene_counts: dict[str, int] = field(default_factory=dict)
    manifest: dict = field(default_factory=dict)
    shown_scene: Path | None = None
    """A dataset's views are those of this scene, its first (the others are not read)."""
    mesh_problem: str | None = None
    """Why a sequence's object.ply cannot be read (align does not need it, eval does)."""
    notes: tuple[str, ...] = ()
    """What reading the views had to say (an isolation that removed nothing)."""

    @property
    def has_ground_truth_poses(self) -> bool:
        return bool(self.views) and all(v.has_pose for v in self.views)


def summarise_view(view_id: int, view: View, folder: Path | None = None) -> ViewSummary:
    """folder: where the view's files are (None: a recording, normals from depth)."""
    valid = view.depth[view.mask]
    has_normals = folder is not None and (folder / f"normal{view_id}.png").is_file()
    lo, hi = (float(valid.min()), float(valid.max())) if valid.size else (math.nan, math.nan)
    return ViewSummary(view_id, view.shape[1], view.shape[0], int(valid.size), lo, hi,
                       view.has_pose, "file" if has_normals else "depth")


def describe(path: Path, depth_scale: float = DEFAULT_DEPTH_SCALE,
             isolation: Isolation | None = None) -> PathSummary:
    """Read what is at `path` (checking it) and summarise it; depth_scale: an RGB-D
    recording's raw depth units per metre; isolation: what of each view of a sequence or
    recording to keep (align's --depth-range, --remove-plane), None for everything."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: does not exist")
    dataset = path.is_dir() and is_dataset(path)
    pair_scene = (path / "flow0.png").is_file()
    if (dataset or pair_scene) and isolation is not None and isolation.active:
        raise InputError(f"{path}: --depth-range and --remove-plane apply to sequences and "
                         "recordings, and this is pairs")
    if dataset:
        return _describe_dataset(path)
    if path.is_dir() and is_rgbd_recording(path):
        recording = read_scans(path, depth_scale, isolation)
        return PathSummary(path, "rgbd", [summarise_view(i, v) for i, v in enumerate(recording.views)],
                           notes=recording.notes)
    if pair_scene:
        pair = read_pair(path)
        return PathSummary(path, "pair", [summarise_view(0, pair.view0, path),
                                          summarise_view(1, pair.view1, path)],
                           has_flow=pair.flow01 is not None,
                           has_dense_flow=pair.flowdense01 is not None)
    seq = read_scans(path, depth_scale, isolation)
    problem = None
    if seq.mesh_path is not None:
        try:
            read_mesh(seq.mesh_path)
        except InputError as err:
            problem = str(err)
    views = [summarise_view(k, v, path) for k, v in zip(seq.view_ids, seq.views)]
    return PathSummary(path, "sequence", views,
                       has_mesh=seq.mesh_path is not None and problem is None, mesh_problem=problem,
                       notes=seq.notes)


def _describe_dataset(path: Path) -> PathSummary:
    manifest = read_manifest(path) if (path / "dataset.json").is_file() else {}
    counts = {split: len(list_scenes(path, split)) for split in SPLITS}
    summary = PathSummary(path, "dataset", scene_counts=counts, manifest=manifest)
    first = next((list_scenes(path, s)[0] for s in SPLITS if counts[s]), None)
    if first is not None:
        summary.shown_scene = first
        pair = read_pair(first)
        summary.views = [summarise_view(0, pair.view0, first), summarise_view(1, pair.view1, first)]
        summary.has_flow = pair.flow01 is not None
        summary.has_dense_flow = pair.flowdense01 is not None
    return summary


def depth_span(summary: PathSummary) -> tuple[float, float]:
    """(least, greatest) depth over the views, of those with valid pixels (NaN: none)."""
    lows = [v.depth_min for v in summary.views if v.valid_pixels]
    highs = [v.depth_max for v in summary.views if v.valid_pixels]
    return (min(lows), max(highs)) if lows else (math.nan, math.nan)
