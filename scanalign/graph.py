"""The chain graph: odometry and loop-closure edges, world poses, pose-graph optimisation.

Conventions. An edge (source, target) carries T_target_from_source (source camera points
-> target camera points), the pose `register_pair(view_source, view_target)` returns. A
node carries T_world_from_view. Open3D uses the same two conventions (its reconstruction
system adds PoseGraphEdge(s, t, T_t_from_s) and PoseGraphNode(inv(T_t_from_0))), which
tests/test_graph.py checks on a loop with injected drift.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from scanalign.geometry.transforms import invert, rotation_angle_deg

_reg = o3d.pipelines.registration


@dataclass(frozen=True)
class PoseEdge:
    """A registered pair. information: (6, 6); uncertain: a loop-closure or skip edge,
    which the optimisation may prune."""

    source: int
    target: int
    T_target_from_source: np.ndarray
    information: np.ndarray
    uncertain: bool = False


@dataclass(frozen=True)
class GraphOptions:
    """Open3D global optimisation (Levenberg-Marquardt with a line process).

    max_correspondence_distance: fraction of the object size; an uncertain edge whose
    residual moves its points (RMS) by more than about this is pruned. It must exceed
    the drift the loop is to correct (4 degrees about the object's centre move its
    points about 3.5 % of the size) and stay well below what a wrong edge does (tens
    of percent).
    """

    max_correspondence_distance: float = 0.05
    edge_prune_threshold: float = 0.25
    preference_loop_closure: float = 1.0
    max_iterations: int = 100


@dataclass(frozen=True)
class GraphResult:
    """World poses of the views that could be aligned.

    T_world_from_view: view id -> (4, 4) after optimisation; views outside the aligned
    part are absent. T_world_chained: the same, chained along the edges before it.
    pruned: (source, target) of the uncertain edges the optimisation dropped.
    pose_graph: the optimised Open3D graph; its node i is view `views[i]`.
    root: the view that fixes the world frame (its anchor, or its camera frame).
    """

    T_world_from_view: dict[int, np.ndarray]
    T_world_chained: dict[int, np.ndarray]
    pruned: tuple[tuple[int, int], ...]
    pose_graph: _reg.PoseGraph
    views: tuple[int, ...]
    root: int


def largest_consistent_part(view_ids: Sequence[int], edges: Sequence[PoseEdge]) -> list[int]:
    """The connected component of `edges` with the most views (ties: the lowest view)."""
    return max(connected_parts(view_ids, edges), key=lambda part: (len(part), -part[0]))


def connected_parts(view_ids: Iterable[int], edges: Iterable) -> list[list[int]]:
    """The views joined by `edges` (anything with a source and a target view), part by
    part, each sorted; edges to other views are ignored."""
    parent = {v: v for v in view_ids}

    def root(v: int) -> int:
        while parent[v] != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    for e in edges:
        if e.source in parent and e.target in parent:
            parent[root(e.source)] = root(e.target)
    parts: dict[int, list[int]] = {}
    for v in sorted(parent):
        parts.setdefault(root(v), []).append(v)
    return list(parts.values())


def chain_poses(edges: Sequence[PoseEdge], root: int,
                T_world_from_root: np.ndarray) -> dict[int, np.ndarray]:
    """World poses by walking the edges from `root`, preferring certain edges.

    T_world_from_target = T_world_from_source inv(T_target_from_source) and back.
    Returns the poses of every view reachable from `root`.
    """
    poses = {root: np.asarray(T_world_from_root, dtype=np.float64)}
    ordered = sorted(edges, key=lambda e: e.uncertain)
    while True:
        for e in ordered:
            if e.source in poses and e.target not in poses:
                poses[e.target] = poses[e.source] @ invert(e.T_target_from_source)
                break
            if e.target in poses and e.source not in poses:
                poses[e.source] = poses[e.target] @ e.T_target_from_source
                break
        else:
            return poses


def closes_loop(steps_T_next_from_prev: Sequence[np.ndarray | None], reach: float = 1.5) -> bool:
    """Whether a turntable sequence came round to its first view.

    steps_T_next_from_prev: the (4, 4) pose of each step, None where a step is unknown
    (taken as the mean of the known ones). The steps' rotations about their mean axis
    must sum to about 360 degrees, within `reach` mean steps; when every step is known,
    the chained pose must also bring the last view back within `reach` mean steps.
    """
    known = [T[:3, :3] for T in steps_T_next_from_prev if T is not None]
    if len(steps_T_next_from_prev) < 2 or not known:
        return False
    rotvecs = Rotation.from_matrix(np.stack(known)).as_rotvec()
    axis = rotvecs.sum(axis=0)
    axis /= max(np.linalg.norm(axis), 1e-12)
    mean_step = float(np.degrees(np.mean(rotvecs @ axis)))
    if mean_step * (len(steps_T_next_from_prev) + reach) < 360.0:
        return False
    if len(known) < len(steps_T_next_from_prev):
        return True
    R_last_from_first = np.eye(3)
    for R in known:
        R_last_from_first = R @ R_last_from_first
    return rotation_angle_deg(R_last_from_first) <= reach * mean_step


def optimise(view_ids: Sequence[int], edges: Sequence[PoseEdge], size: float,
             options: GraphOptions | None = None,
             anchors: Mapping[int, np.ndarray] | None = None) -> GraphResult:
    """World poses of the largest consistently aligned part of `view_ids`.

    The part's lowest view is the root, fixed at its anchor (a known T_world_from_view,
    such as the ground truth) or else at the identity; poses are chained along the
    edges, then optimised with every edge. size: the object size (scene units) that
    scales the correspondence distance.
    """
    options = options or GraphOptions()
    part = largest_consistent_part(view_ids, edges)
    index = {v: i for i, v in enumerate(part)}
    inside = [e for e in edges if e.source in index and e.target in index]
    initial = chain_poses(inside, part[0], (anchors or {}).get(part[0], np.eye(4)))
    graph = _reg.PoseGraph()
    for v in part:
        graph.nodes.append(_reg.PoseGraphNode(initial[v]))
    for e in inside:
        graph.edges.append(_reg.PoseGraphEdge(index[e.source], index[e.target],
                                              e.T_target_from_source, e.information,
                                              uncertain=e.uncertain))
    _run_optimisation(graph, size, options)
    kept = {(part[e.source_node_id], part[e.target_node_id]) for e in graph.edges}
    pruned = tuple((e.source, e.target) for e in inside if (e.source, e.target) not in kept)
    # Pruning a bridging uncertain edge would cut the part: keep the larger side.
    connected = largest_consistent_part(part, [e for e in inside if (e.source, e.target) in kept])
    poses = {v: np.array(graph.nodes[index[v]].pose) for v in connected}
    chained = {v: initial[v] for v in connected}
    return GraphResult(poses, chained, pruned, graph, tuple(part), part[0])


def _run_optimisation(graph: _reg.PoseGraph, size: float, options: GraphOptions) -> None:
    """Open3D global optimisation in place; node 0 (the root) stays fixed."""
    option = _reg.GlobalOptimizationOption(
        max_correspondence_distance=options.max_correspondence_distance * size,
        edge_prune_threshold=options.edge_prune_threshold,
        preference_loop_closure=options.preference_loop_closure,
        reference_node=0)
    criteria = _reg.GlobalOptimizationConvergenceCriteria()
    criteria.max_iteration = options.max_iterations
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        _reg.global_optimization(graph, _reg.GlobalOptimizationLevenbergMarquardt(),
                                 criteria, option)


def view_indexed_graph(graph: _reg.PoseGraph, graph_views: Sequence[int], n_views: int,
                       T_world_from_view: Mapping[int, np.ndarray]) -> _reg.PoseGraph:
    """The graph as a file should hold it: node k is view k for every one of the n_views
    (what Open3D's tools assume of a pose graph's node index), with its final pose
    T_world_from_view (4, 4); a view that is not aligned keeps the identity and no edge.
    graph's node i is view graph_views[i]; only its edges between aligned views are kept
    (an edge to a view that pruning cut off has no pose at its other end)."""
    out = _reg.PoseGraph()
    for k in range(n_views):
        out.nodes.append(_reg.PoseGraphNode(np.asarray(T_world_from_view.get(k, np.eye(4)))))
    for edge in graph.edges:
        source, target = graph_views[edge.source_node_id], graph_views[edge.target_node_id]
        if source in T_world_from_view and target in T_world_from_view:
            out.edges.append(_reg.PoseGraphEdge(source, target, edge.transformation,
                                                edge.information, uncertain=edge.uncertain,
                                                confidence=edge.confidence))
    return out
