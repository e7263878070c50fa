"""Alignment outputs on disk: binary PLY clouds and meshes, the poses report (JSON) and the
Open3D pose graph (JSON). Every file is written to a temporary name in its folder and
renamed, so a failed write leaves nothing behind. Open3D's writers report success
even when the disk fills halfway, so each file Open3D writes is checked for the size its
PLY header promises (or, for the pose graph, that its JSON reads back) before it is
renamed.

Poses JSON: {"convention": ..., "world": ..., "views": [{"view": k,
"T_world_from_view": 4x4 rows or null}], "pairs": [one object per pair report],
"provenance": {what made it: version, input, options, weights and their sha256}}, where
T_world_from_view maps view-k camera points to world points (X_world = T X_cam_k).
Both JSON outputs keep 10 significant digits of each matrix's largest entry (and of each
number): the same input writes the same bytes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import open3d as o3d

from scanalign.errors import InputError
from scanalign.geometry.transforms import is_rigid
from scanalign.io.atomic import atomic_path, write_json
from scanalign.io.files import read_json_object, stderr_silenced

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
    with atomic_path(Path(path)) as tmp, _open3d_quiet():
        if not o3d.t.io.write_point_cloud(str(tmp), points, write_ascii=False, compressed=False):
            raise OSError("Open3D could not write the point cloud")
        check_ply_complete(tmp)


def write_mesh(path: Path, mesh: o3d.geometry.TriangleMesh) -> None:
    """A binary PLY triangle mesh."""
    with atomic_path(Path(path)) as tmp, _open3d_quiet():
        if not o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False, compressed=False):
            raise OSError("Open3D could not write the mesh")
        check_ply_complete(tmp)


def write_pose_graph(path: Path, pose_graph: o3d.pipelines.registration.PoseGraph) -> None:
    """The Open3D pose graph JSON (nodes: T_world_from_view; edges: T_target_from_source);
    `align` writes node k for view k (graph.view_indexed_graph)."""
    with atomic_path(Path(path)) as tmp, _open3d_quiet():
        o3d.io.write_pose_graph(str(tmp), _rounded_graph(pose_graph))  # returns None, success or not
        try:
            json.loads(tmp.read_bytes())
        except ValueError:
            raise OSError("Open3D wrote an incomplete pose graph (is the disk full?)") from None


@contextlib.contextmanager
def _open3d_quiet() -> Iterator[None]:
    """Open3D's messages (stdout) and its PLY library's (stderr) off while it writes: a
    failed write is reported once, as the OutputError that names the file."""
    with stderr_silenced(), o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        yield


_PLY_TYPE_BYTES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2,
                   "int16": 2, "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4,
                   "float": 4, "float32": 4, "double": 8, "float64": 8}


def check_ply_complete(path: Path) -> None:
    """OSError unless the binary PLY at `path` is as long as its header says: every
    element's fixed-size properties, and list properties as triangles (one count, three
    indices: how Open3D writes a mesh's faces). An ASCII PLY is not checked."""
    data_start, expected = _ply_expected_size(Path(path))
    if expected is None:
        return
    size = Path(path).stat().st_size - data_start
    if size != expected:
        raise OSError(f"the PLY came out {size} bytes of data where its header promises "
                      f"{expected} (is the disk full?)")


def _ply_expected_size(path: Path) -> tuple[int, int | None]:
    """(bytes of the header, bytes of data its elements need), None for ASCII."""
    with open(path, "rb") as f:
        lines = []
        while not lines or lines[-1].strip() != b"end_header":
            line = f.readline()
            if not line:
                raise OSError("the PLY ends inside its header (is the disk full?)")
            lines.append(line)
        header_bytes = f.tell()
    words = [line.decode("ascii", "replace").split() for line in lines]
    if any(w[:2] == ["format", "ascii"] for w in words):
        return header_bytes, None
    total, count = 0, 0
    for w in words:
        try:
            if w[:1] == ["element"]:
                count = int(w[2])
            elif w[:2] == ["property", "list"]:
                total += count * (_PLY_TYPE_BYTES[w[2]] + 3 * _PLY_TYPE_BYTES[w[3]])
            elif w[:1] == ["property"]:
                total += count * _PLY_TYPE_BYTES[w[1]]
        except (IndexError, KeyError, ValueError):
            raise OSError(f"the PLY's header line {' '.join(w)!r} is not one it can be checked by") from None
    return header_bytes, total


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
    number of views it covers, its world, its pairs, what of the views it kept (its
    provenance's depth window (near, far) or None, and plane removal), and the sha256 of
    each view's depth file (empty where the report does not say)."""

    T_world_from_view: dict[int, np.ndarray]
    n_views: int
    world: str
    pairs: tuple[ReportedPair, ...]
    depth_range: tuple[float | None, float | None] | None = None
    remove_plane: bool = False
    view_sha256: tuple[str, ...] = ()


def read_pose_report(path: Path) -> PoseReport:
    """The poses report at `path`, or InputError naming it, the entry and what is wrong:
    not a JSON object with a 'views' list, an entry without its keys or with a value of
    the wrong type, a view number twice or outside 0..N-1 for N entries, a transform that
    is not a finite rigid 4x4. (Which views a pair may name is the sequence's to say.)"""
    path = Path(path)
    report = read_json_object(path)
    try:
        views = _entries(report, "views", required=True)
        poses = _view_poses(views)
        pairs = tuple(_pair(p, i) for i, p in enumerate(_entries(report, "pairs")))
        made = report.get("provenance", {})
        if not isinstance(made, dict):
            raise ValueError("provenance: expected an object")
        window = made.get("depth_range")
        if window is not None and not (isinstance(window, list) and len(window) == 2
                                       and all(x is None or type(x) in (int, float) for x in window)):
            raise ValueError(f"provenance: depth_range {window!r} is not [near, far]")
        hashes = made.get("view_sha256", [])
        if not isinstance(hashes, list) or not all(isinstance(h, str) for h in hashes):
            raise ValueError("provenance: view_sha256 is not a list of texts")
    except ValueError as err:
        raise InputError(f"{path}: {err}") from None
    return PoseReport(poses, len(views), str(report.get("world", "unknown")), pairs,
                      None if window is None else tuple(window), made.get("remove_plane", False) is True,
                      tuple(hashes))


def _entries(report: dict, key: str, required: bool = False) -> list:
    """report[key], a list of objects (an absent key: none, unless `required`)."""
    entries = report.get(key, None if required else [])
    if not isinstance(entries, list):
        raise ValueError(f"not a poses report (no '{key}' list)" if required else f"'{key}' is not a list")
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise ValueError(f"{key}[{i}]: expected an object")
    return entries


def _view_poses(views: list[dict]) -> dict[int, np.ndarray]:
    """View number -> T_world_from_view (4, 4) of the views that have one."""
    poses, seen = {}, set()
    for i, entry in enumerate(views):
        if "view" not in entry or "T_world_from_view" not in entry:
            raise ValueError(f"views[{i}]: expected an object with 'view' and 'T_world_from_view'")
        k = entry["view"]
        if type(k) is not int or not 0 <= k < len(views):
            raise ValueError(f"views[{i}]: view {k!r} is not a number from 0 to {len(views) - 1}")
        if k in seen:
            raise ValueError(f"views[{i}]: view {k} appears twice")
        seen.add(k)
        if entry["T_world_from_view"] is not None:
            poses[k] = _rigid(entry["T_world_from_view"], f"view {k}")
    return poses


_PAIR_TYPES = {"source": int, "target": int, "kind": str, "method": str, "registered": bool, "pruned": bool}
"""A reported pair's keys and their JSON types (exactly: true is no view number, 1 no flag)."""


def _pair(p: dict, i: int) -> ReportedPair:
    for key, kind in _PAIR_TYPES.items():
        if type(p.get(key)) is not kind or (kind is int and p[key] < 0):
            raise ValueError(f"pairs[{i}]: {key} is missing or of the wrong type")
    name = f"pair {p['source']}->{p['target']}"
    return ReportedPair(p["source"], p["target"], p["kind"], p["method"], p["registered"], p["pruned"],
                        _rigid(p.get("T_target_from_source"), name))


def read_poses(path: Path) -> dict[int, np.ndarray]:
    """The T_world_from_view (4, 4) of every aligned view of a poses report."""
    return read_pose_report(path).T_world_from_view


def _rigid(rows, name: str) -> np.ndarray:
    """The (4, 4) rigid transform `rows` of entry `name`; ValueError saying why not: not
    4x4 numbers, not finite, not a rotation and a translation."""
    try:
        T = np.array(rows, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: the transform is not a 4x4 matrix of numbers") from None
    if T.shape != (4, 4):
        raise ValueError(f"{name}: the transform has shape {T.shape}, not 4x4")
    if not np.isfinite(T).all():
        raise ValueError(f"{name}: the transform holds NaN or infinity")
    if not is_rigid(T):
        raise ValueError(f"{name}: the transform is not rigid (a rotation and a translation)")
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
