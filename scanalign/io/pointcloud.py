"""Alignment outputs on disk: binary PLY clouds and meshes, the poses report (JSON) and the
Open3D pose graph (JSON). Every file is written to a temporary name in its folder and
renamed, so a failed write leaves nothing behind.

Poses JSON: {"convention": ..., "world": ..., "views": [{"view": k,
"T_world_from_view": 4x4 rows or null}], "pairs": [one object per pair report],
"provenance": {what made it: version, input, options, weights and their sha256}}, where
T_world_from_view maps view-k camera points to world points (X_world = T X_cam_k).
Both JSON outputs keep 10 significant digits of each matrix's largest entry (and of each
number): the same input writes the same bytes.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import open3d as o3d

from scanalign.errors import InputError
from scanalign.io.atomic import atomic_path, write_json

if TYPE_CHECKING:
    from scanalign.pipeline import PairReport, Provenance

CONVENTION = "T_world_from_view maps view camera points to world points: X_world = T X_cam"
SIGNIFICANT_DIGITS = 10
"""Digits the JSON outputs keep of each matrix (and number). Open3D's multi-threaded ICP
sums in no fixed order, so two runs differ by about 1e-15; at 10 digits their files are
the same."""


def write_point_cloud(path: Path, cloud: o3d.geometry.PointCloud) -> None:
    """A binary little-endian PLY with float positions and normals (if present) and
    8-bit colours (if present). Single precision keeps a point to 1e-7 of its distance
    from the origin (0.1 um at 1 m) in half the size of doubles."""
    points = o3d.t.geometry.PointCloud()
    points.point.positions = o3d.core.Tensor(np.asarray(cloud.points, np.float32))
    if cloud.has_normals():
        points.point.normals = o3d.core.Tensor(np.asarray(cloud.normals, np.float32))
    if cloud.has_colors():
        points.point.colors = o3d.core.Tensor(
            np.clip(np.rint(np.asarray(cloud.colors) * 255), 0, 255).astype(np.uint8))
    with atomic_path(Path(path)) as tmp:
        if not o3d.t.io.write_point_cloud(str(tmp), points, write_ascii=False, compressed=False):
            raise OSError(f"{path}: Open3D could not write the point cloud")


def write_mesh(path: Path, mesh: o3d.geometry.TriangleMesh) -> None:
    """A binary PLY triangle mesh."""
    with atomic_path(Path(path)) as tmp:
        if not o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False, compressed=False):
            raise OSError(f"{path}: Open3D could not write the mesh")


def write_pose_graph(path: Path, pose_graph: o3d.pipelines.registration.PoseGraph) -> None:
    """The Open3D pose graph JSON (nodes: T_world_from_view; edges: T_target_from_source);
    `align` writes node k for view k (graph.view_indexed_graph)."""
    with atomic_path(Path(path)) as tmp:
        o3d.io.write_pose_graph(str(tmp), _rounded_graph(pose_graph))  # returns None, success or not
        if tmp.stat().st_size == 0:
            raise OSError(f"{path}: Open3D could not write the pose graph")


def write_poses(path: Path, n_views: int, T_world_from_view: Mapping[int, np.ndarray],
                pairs: Sequence[PairReport], world: str,
                provenance: Provenance | None = None) -> None:
    """The poses report; views without a pose (not aligned) get null; provenance: what
    made it (written empty when None)."""
    views = [{"view": k, "T_world_from_view": _jsonable(T_world_from_view.get(k))}
             for k in range(n_views)]
    write_json(Path(path), {"convention": CONVENTION, "world": world, "views": views,
                            "pairs": [_jsonable(pair) for pair in pairs],
                            "provenance": _jsonable(provenance) if provenance is not None else {}})


@dataclasses.dataclass(frozen=True)
class ReportedPair:
    """One pair of a poses report, as `align` wrote it (its PairReport's fields that a
    measurement needs); T_target_from_source: (4, 4)."""

    source: int
    target: int
    kind: str
    method: str
    registered: bool
    pruned: bool
    T_target_from_source: np.ndarray


@dataclasses.dataclass(frozen=True)
class PoseReport:
    """A poses report read back: T_world_from_view (4, 4) of every aligned view, the
    number of views it covers, its world, its pairs, and what of the views it kept
    (its provenance's depth window (near, far) or None, and plane removal)."""

    T_world_from_view: dict[int, np.ndarray]
    n_views: int
    world: str
    pairs: tuple[ReportedPair, ...]
    depth_range: tuple[float | None, float | None] | None = None
    remove_plane: bool = False


def read_pose_report(path: Path) -> PoseReport:
    """The poses report at `path`, or InputError naming it and what is wrong."""
    path = Path(path)
    try:
        report = json.loads(path.read_text())
        poses = {int(entry["view"]): _matrix(entry["T_world_from_view"])
                 for entry in report["views"] if entry["T_world_from_view"] is not None}
        pairs = tuple(ReportedPair(int(p["source"]), int(p["target"]), str(p["kind"]), str(p["method"]),
                                   bool(p["registered"]), bool(p["pruned"]),
                                   _matrix(p["T_target_from_source"]))
                      for p in report.get("pairs", []))
        made = report.get("provenance", {})
        window = made.get("depth_range")
        depth_range = None if window is None else tuple(None if x is None else float(x) for x in window)
        return PoseReport(poses, len(report["views"]), str(report.get("world", "unknown")), pairs,
                          depth_range, bool(made.get("remove_plane", False)))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise InputError(f"{path}: not a readable poses report ({err})") from None


def read_poses(path: Path) -> dict[int, np.ndarray]:
    """The T_world_from_view (4, 4) of every aligned view of a poses report."""
    return read_pose_report(path).T_world_from_view


def _matrix(rows) -> np.ndarray:
    T = np.array(rows, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"a pose is not a finite 4x4 matrix: {rows!r:.60}")
    return T


def rounded(values) -> np.ndarray:
    """The numbers rounded to SIGNIFICANT_DIGITS digits of the largest of them: a matrix's
    entries that should be 0 hold noise at that scale, not at their own."""
    values = np.asarray(values, dtype=np.float64)
    finite = np.abs(values[np.isfinite(values)])
    if finite.size == 0 or finite.max() == 0:
        return values
    decimals = SIGNIFICANT_DIGITS - 1 - int(np.floor(np.log10(finite.max())))
    return np.round(values, decimals) + 0.0  # + 0.0 turns -0.0 into 0.0


def _rounded_graph(graph: o3d.pipelines.registration.PoseGraph) -> o3d.pipelines.registration.PoseGraph:
    """A copy of the graph with every pose, transformation and information matrix rounded."""
    reg = o3d.pipelines.registration
    copy = reg.PoseGraph()
    for node in graph.nodes:
        copy.nodes.append(reg.PoseGraphNode(rounded(node.pose)))
    for edge in graph.edges:
        copy.edges.append(reg.PoseGraphEdge(edge.source_node_id, edge.target_node_id,
                                            rounded(edge.transformation), rounded(edge.information),
                                            edge.uncertain, rounded([edge.confidence])[0]))
    return copy


def _jsonable(value):
    """Dataclasses, arrays, tuples and numpy scalars -> JSON-ready values, floats rounded
    to SIGNIFICANT_DIGITS."""
    if dataclasses.is_dataclass(value):
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return rounded(value).tolist() if value.dtype.kind == "f" else value.tolist()
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return float(rounded([value])[0])
    return value


def read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64) of a triangle mesh file.

    Read by trimesh, which raises on a damaged file where Open3D prints to the terminal
    and returns what it got."""
    import logging

    import trimesh

    # trimesh logs its doubts about a file; the InputError below says what matters.
    logging.getLogger("trimesh").addHandler(logging.NullHandler())
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as err:  # trimesh raises many kinds for a damaged file
        raise InputError(f"{path}: not a readable triangle mesh ({err})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(f"{path}: not a readable triangle mesh (no triangles)")
    vertices, faces = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    if not np.isfinite(vertices).all():
        raise InputError(f"{path}: mesh vertices are not finite")
    bad = faces[(faces < 0) | (faces >= len(vertices))]
    if bad.size:
        raise InputError(f"{path}: a face names vertex {int(bad[0])}, the mesh has "
                         f"{len(vertices)} (0 to {len(vertices) - 1})")
    return vertices, faces
