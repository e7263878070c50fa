"""align_sequence end to end on small rendered turntables, and its written outputs."""

import dataclasses
import gc
import json
import weakref

import cv2
import numpy as np
import open3d as o3d
import pytest
import trimesh

from scanalign.errors import InputError, OutputError, RegistrationError
from scanalign.fuse import FuseOptions, MeshOptions, fuse_views
from scanalign.geometry.transforms import (
    invert,
    make_transform,
    rotation_angle_deg,
    rotation_error_deg,
)
from scanalign.io.pointcloud import read_poses
from scanalign.pipeline import (
    FIXED_STEP_METHOD,
    TURNTABLE_METHOD,
    AlignOptions,
    AlignOutputs,
    align_sequence,
    check_outputs,
    loop_is_closed,
    write_outputs,
)
from scanalign.preview import preview_image
from scanalign.register import (
    GLOBAL_METHOD,
    IcpOptions,
    IcpStage,
    JointOptions,
    PoseHypothesis,
    RegisterOptions,
)
from scanalign.scan import View
from tests.register.scenes import (
    cached_turntable,
    gt_T_1_from_0,
    intrinsics,
    perturbed,
    render_view,
    ring_extrinsics,
)


def world_errors_deg(result, views) -> dict[int, float]:
    """Rotation error of each aligned view's world pose against its ground truth."""
    return {k: rotation_error_deg(T[:3, :3], invert(make_transform(views[k].R, views[k].t))[:3, :3])
            for k, T in result.T_world_from_view.items()}


def gt_estimator(v0: View, v1: View) -> list[PoseHypothesis]:
    return [PoseHypothesis("gt", gt_T_1_from_0(v0, v1))]


def wrong_estimator(v0: View, v1: View) -> list[PoseHypothesis]:
    return [PoseHypothesis("net", perturbed(gt_T_1_from_0(v0, v1), v0, 100.0, axis=(0, 1, 0)))]


def turntable4_with_two_wrong_pairs():
    """A 4 x 90 degree turntable and an estimator whose starts for 0 -> 1 and 2 -> 3 ICP
    cannot recover from, each wrong its own way so that they agree on no step; the
    starts of 1 -> 2 and 3 -> 0 are right."""
    views = cached_turntable(4, 90)
    wrong_axes = {id(views[0]): (0, 1, 0), id(views[2]): (1, 0, 0)}

    def two_wrong(v0: View, v1: View) -> list[PoseHypothesis]:
        if id(v0) in wrong_axes:
            return [PoseHypothesis("net", perturbed(gt_T_1_from_0(v0, v1), v0, 100.0,
                                                    axis=wrong_axes[id(v0)]))]
        return gt_estimator(v0, v1)

    return views, two_wrong


def torus_view(width=96, height=80) -> View:
    """A different object from the same ring camera: it cannot register with the blob."""
    mesh = o3d.geometry.TriangleMesh.create_torus(torus_radius=0.9, tube_radius=0.35)
    mesh.compute_vertex_normals()
    R, t = ring_extrinsics(60.0)
    return render_view(mesh, R, t, intrinsics(width, height), width, height)


@pytest.fixture(scope="module")
def turntable8():
    return cached_turntable(8, 45)


@pytest.fixture(scope="module")
def aligned8(turntable8):
    calls = []
    result = align_sequence(turntable8, progress=lambda *args: calls.append(args))
    return result, calls


class TestAlignSequence:
    def test_every_view_within_one_degree(self, aligned8, turntable8):
        result, _ = aligned8
        errors = world_errors_deg(result, turntable8)
        assert sorted(errors) == list(range(8))
        assert max(errors.values()) < 1.0
        assert result.world == "ground-truth frame of view 0"
        assert result.warnings == ()

    def test_loop_detected_and_closed(self, aligned8):
        result, _ = aligned8
        assert result.loop_closed
        loop = [p for p in result.pairs if p.kind == "loop"]
        assert [(p.source, p.target) for p in loop] == [(7, 0)]
        assert loop[0].registered and not loop[0].pruned
        assert result.loop_correction_deg < 2.0
        assert len(result.pose_graph.edges) == 8

    def test_pair_reports(self, aligned8):
        result, _ = aligned8
        odometry = [p for p in result.pairs if p.kind == "odometry"]
        assert [(p.source, p.target) for p in odometry] == [(k, k + 1) for k in range(7)]
        for p in odometry:
            assert p.step_deg == pytest.approx(45.0, abs=1.0)
            assert p.registered and p.verdict == "ok"
            assert p.method in ("identity", GLOBAL_METHOD, TURNTABLE_METHOD, FIXED_STEP_METHOD)
            assert 0 < p.rmse_relative < 0.02

    def test_turntable_repairs_before_the_fallback(self, aligned8):
        # The identity fails on some 45-degree steps; the step of the pairs that passed
        # repairs them, and FPFH + RANSAC never runs for them.
        result, calls = aligned8
        repaired = [p for p in result.pairs if p.method in (TURNTABLE_METHOD, FIXED_STEP_METHOD)]
        assert repaired
        assert not any(p.fallback_used for p in repaired)
        assert {(p.source, p.target) for p in repaired} <= set(result.rechecked)
        assert not any(stage == "fallback" for stage, *_ in calls)

    def test_fused_cloud_and_timings(self, aligned8):
        result, _ = aligned8
        assert len(result.cloud.points) > 5000
        assert set(np.unique(result.cloud.view_ids)) == set(range(8))
        times = result.times
        assert times.total == pytest.approx(times.prepare + times.pairwise + times.turntable
                                            + times.loop + times.graph + times.joint + times.fuse)
        assert times.pairwise > 0

    def test_progress_reports_every_stage(self, aligned8):
        _, calls = aligned8
        stages = [c[0] for c in calls]
        assert list(dict.fromkeys(stages)) == ["prepare", "pairwise", "turntable", "loop closure",
                                              "pose graph", "joint refinement", "fuse"]
        last = {c[0]: c for c in calls}
        assert all(done == total for _, done, total, _ in last.values())
        assert last["pairwise"][1:3] == (7, 7)
        # Each stage opens before its first item, so its elapsed time counts the item.
        first = {}
        for stage, done, total, _ in calls:
            first.setdefault(stage, (done, total))
        assert first["prepare"] == (0, 8) and first["pairwise"] == (0, 7)
        assert all(done == 0 for done, _ in first.values())

    def test_network_hypotheses_are_used(self):
        views = cached_turntable(4, 45)
        result = align_sequence(views, AlignOptions(loop=False), pose_estimator=gt_estimator)
        assert [p.method for p in result.pairs] == ["gt"] * 3
        assert not any(p.fallback_used for p in result.pairs)
        assert max(world_errors_deg(result, views).values()) < 0.5

    def test_a_loop_edge_the_chain_registers_never_runs_the_estimator(self, turntable8):
        pairs_seen = []

        def counting(v0: View, v1: View) -> list[PoseHypothesis]:
            index = {id(v): k for k, v in enumerate(turntable8)}
            pairs_seen.append((index[id(v0)], index[id(v1)]))
            return gt_estimator(v0, v1)

        result = align_sequence(turntable8, pose_estimator=counting)
        loop = result.pairs[-1]
        assert (loop.kind, loop.method, loop.registered) == ("loop", "chain", True)
        assert pairs_seen == [(k, k + 1) for k in range(7)]

    def test_fallback_replaces_a_wrong_network_pose(self):
        views = cached_turntable(3, 45)
        result = align_sequence(views, pose_estimator=wrong_estimator)
        assert [p.method for p in result.pairs] == [GLOBAL_METHOD] * 2
        assert all(p.fallback_used and p.registered for p in result.pairs)
        assert max(world_errors_deg(result, views).values()) < 0.5

    def test_the_estimates_are_let_go_before_fusion(self):
        # A network estimate holds the pair's flow at full resolution: once its pair is
        # registered, nothing should keep it (passed or not) through the later stages.
        class Estimate:
            def __init__(self, T):
                self.T = T

        alive = []

        def estimator(v0: View, v1: View) -> list[PoseHypothesis]:
            estimate = Estimate(gt_T_1_from_0(v0, v1))
            alive.append(weakref.ref(estimate))
            wrong = perturbed(estimate.T, v0, 100.0, axis=(0, 1, 0)) if len(alive) % 2 else estimate.T
            return [PoseHypothesis("net", wrong),
                    PoseHypothesis("refined", lambda: estimate.T, last_resort=True)]

        held_at_fusion = []

        def progress(stage, done, total, status):
            if stage == "fuse" and done == 0:
                gc.collect()
                held_at_fusion.append(sum(ref() is not None for ref in alive))

        align_sequence(cached_turntable(4, 45), pose_estimator=estimator, progress=progress)
        assert len(alive) >= 3 and held_at_fusion == [0]

    def test_turntable_step_repairs_a_pair_that_failed(self):
        views = cached_turntable(6, 45)

        def one_wrong(v0: View, v1: View) -> list[PoseHypothesis]:
            wrong = v0 is views[2]  # pair 2 -> 3 gets a start ICP cannot recover from
            return wrong_estimator(v0, v1) if wrong else gt_estimator(v0, v1)

        no_fallback = RegisterOptions(fallback=False)
        result = align_sequence(views, AlignOptions(register=no_fallback, loop=False),
                                pose_estimator=one_wrong)
        assert result.rechecked == ((2, 3),)
        assert rotation_angle_deg(result.turntable_step.T[:3, :3]) == pytest.approx(45.0, abs=0.5)
        repaired = result.pairs[2]
        assert repaired.registered and repaired.method.startswith(TURNTABLE_METHOD)
        assert len(result.aligned_views) == 6
        assert max(world_errors_deg(result, views).values()) < 1.0
        without = align_sequence(views, AlignOptions(register=no_fallback, loop=False,
                                                     turntable=None), pose_estimator=one_wrong)
        assert not without.pairs[2].registered and without.turntable_step is None

    def test_the_loop_edge_of_a_full_turn_counts_towards_the_step(self):
        views, two_wrong = turntable4_with_two_wrong_pairs()
        options = AlignOptions(register=RegisterOptions(fallback=False), loop=True)
        result = align_sequence(views, options, pose_estimator=two_wrong)
        assert sorted(result.rechecked) == [(0, 1), (2, 3)]
        assert rotation_angle_deg(result.turntable_step.T[:3, :3]) == pytest.approx(90.0, abs=0.5)
        assert len(result.aligned_views) == 4
        assert max(world_errors_deg(result, views).values()) < 1.0
        odometry_only = align_sequence(views, dataclasses.replace(options, loop=False),
                                       pose_estimator=two_wrong)
        assert odometry_only.turntable_step is None
        assert len(odometry_only.aligned_views) < 4

    def test_one_pair_that_completes_the_turn_repairs_the_others(self):
        # Only 1 -> 2 is right: one pair against two, and the chained odometry closes no
        # loop. The full turn's vote makes 1 -> 2 the step, 0 -> 1 is repaired from it,
        # the chain now comes round, and the loop edge joins the step.
        views, two_wrong = turntable4_with_two_wrong_pairs()
        options = AlignOptions(register=RegisterOptions(fallback=False))
        result = align_sequence(views, options, pose_estimator=two_wrong)
        assert result.turntable_step.full_turn
        # 2 -> 3 fails its verdict after the repair: the loop edge stands in for it and
        # closes no cycle.
        assert [(p.source, p.target) for p in result.pairs if p.registered] == [(0, 1), (1, 2), (3, 0)]
        assert not result.loop_closed
        assert result.rechecked == ((0, 1), (2, 3))
        assert len(result.aligned_views) == 4
        assert max(world_errors_deg(result, views).values()) < 1.0

    def test_views_out_of_order_close_the_loop_from_the_step_and_are_reported(self):
        # Views 3 and 5 swapped: 2 -> 3 and 5 -> 6 turn by 135 degrees and fail, 3 -> 4
        # and 4 -> 5 turn backwards, so the chained odometry comes nowhere near 360
        # degrees. The common 45-degree step still makes a full turn: the loop edge is
        # registered, and the views beyond the broken link join view 0; it closes no
        # cycle, so the loop is not called closed.
        views = list(cached_turntable(8, 45))
        views[3], views[5] = views[5], views[3]
        options = AlignOptions(register=RegisterOptions(fallback=False))
        result = align_sequence(views, options, pose_estimator=gt_estimator)
        assert any(p.kind == "loop" and p.registered and not p.pruned for p in result.pairs)
        assert not result.loop_closed
        assert result.aligned_views == (0, 1, 2, 6, 7)
        assert max(world_errors_deg(result, views).values()) < 1.0
        # 3 -> 4 and 4 -> 5 turn backwards, but their views are left out: no word of them.
        assert not [w for w in result.warnings if "about the turntable axis" in w]

    def test_views_out_of_order_that_align_are_warned_of(self):
        # Views 3 and 4 swapped: 2 -> 3 and 4 -> 5 turn by two steps, 3 -> 4 by one
        # backwards; every pose is right, so every view aligns, with a warning per pair.
        views = list(cached_turntable(8, 45))
        views[3], views[4] = views[4], views[3]
        options = AlignOptions(register=RegisterOptions(fallback=False))
        result = align_sequence(views, options, pose_estimator=gt_estimator)
        assert result.aligned_views == tuple(range(8))
        assert max(world_errors_deg(result, views).values()) < 1.0
        backwards = [w for w in result.warnings if "about the turntable axis" in w]
        assert [w.split(" turns ")[0] for w in backwards] == ["pair 2->3", "pair 3->4", "pair 4->5"]
        turns = [float(w.split(" turns ")[1].split("°")[0]) for w in backwards]
        assert turns == pytest.approx([90.0, -45.0, 90.0], abs=0.5)

    def test_a_sweep_that_barely_turns_closes_no_loop_and_warns_of_no_order(self):
        # Five views 1 degree apart: n steps come back near the start, but make no turn.
        views = cached_turntable(5, 1.0)
        result = align_sequence(views, pose_estimator=gt_estimator)
        assert result.turntable_step is not None and not result.loop_closed
        assert all(p.kind == "odometry" for p in result.pairs)
        assert result.warnings == ()

    def test_joint_refinement_tightens_loose_pairwise_poses(self):
        # Pairwise ICP cut to two coarse iterations leaves the graph's views off by
        # about half a degree to a degree; the joint refinement pulls them in.
        views = cached_turntable(4, 90.0, 160, 128)
        loose = RegisterOptions(icp=IcpOptions(stages=(IcpStage(0.05, 0.02, 2),)))
        options = AlignOptions(register=loose)

        def start_off(v0: View, v1: View) -> list[PoseHypothesis]:
            return [PoseHypothesis("net", perturbed(gt_T_1_from_0(v0, v1), v0, 1.5, axis=(0, 1, 0)))]

        calls = []
        refined = align_sequence(views, options, start_off, lambda *args: calls.append(args[0]))
        graph_only = align_sequence(views, dataclasses.replace(options, joint=None), start_off)
        before, after = world_errors_deg(graph_only, views), world_errors_deg(refined, views)
        assert max(before.values()) > 0.5
        assert max(after.values()) < 0.5 * max(before.values())
        assert graph_only.joint is None and graph_only.times.joint < 1e-3
        assert refined.joint.largest_turn_deg > 0.1
        assert "joint refinement" in calls
        # The fused cloud and the exported pose graph carry the refined poses.
        ids = list(range(4))
        fused = fuse_views(list(views), [refined.T_world_from_view[k] for k in ids], FuseOptions(), ids)
        np.testing.assert_array_equal(fused.points, refined.cloud.points)
        for i, view in enumerate(refined.pose_graph_views):
            np.testing.assert_allclose(refined.pose_graph.nodes[i].pose, refined.T_world_from_view[view])
        assert refined.warnings == ()
        # A limit below the correction holds the views back, and says so.
        tight = dataclasses.replace(options, joint=JointOptions(max_correction_deg=0.01))
        held = align_sequence(views, tight, start_off)
        assert held.joint.held == (1, 2, 3) and held.joint.largest_turn_deg == 0.0
        assert any("joint refinement would have moved them" in w for w in held.warnings)

    def test_the_same_result_every_run(self):
        # Starts 100 degrees off that ICP slides far from, FPFH + RANSAC, the pose graph
        # and the joint refinement: on Open3D's own threads every run ended a little
        # differently (register/threads.py).
        views = cached_turntable(4, 90)
        runs = [align_sequence(views, AlignOptions(pair_workers=workers), wrong_estimator)
                for workers in (2, 2, 1, 3)]  # nor does the number of pair threads matter
        first = runs[0]
        for run in runs[1:]:
            assert run.T_world_from_view.keys() == first.T_world_from_view.keys()
            for k, T in first.T_world_from_view.items():
                assert run.T_world_from_view[k].tobytes() == T.tobytes()
            assert [(p.method, p.fitness, p.inlier_rmse, p.T_target_from_source.tobytes())
                    for p in run.pairs] == [(p.method, p.fitness, p.inlier_rmse,
                                             p.T_target_from_source.tobytes()) for p in first.pairs]
            np.testing.assert_array_equal(run.cloud.points, first.cloud.points)

    def test_registration_runs_on_one_open3d_thread_unless_asked_not_to(self):
        views = cached_turntable(3, 45)

        def open3d_threads_while_pairwise(deterministic: bool) -> set[int]:
            seen = []
            result = align_sequence(views, AlignOptions(deterministic=deterministic),
                                    progress=lambda stage, *_: seen.append(
                                        (stage, o3d.utility.get_max_threads())))
            assert len(result.T_world_from_view) == 3
            return {count for stage, count in seen if stage == "pairwise"}

        assert open3d_threads_while_pairwise(True) == {1}
        assert open3d_threads_while_pairwise(False) == {o3d.utility.get_max_threads()}
        assert o3d.utility.get_max_threads() > 1  # left as it was (CI has 2 cores)

    def test_loop_can_be_refused(self, turntable8):
        result = align_sequence(turntable8[:4], AlignOptions(loop=False))
        assert not result.loop_closed
        assert all(p.kind == "odometry" for p in result.pairs)

    def test_skip_edges(self):
        views = cached_turntable(4, 30)
        result = align_sequence(views, AlignOptions(skip_edges=True, gt_world=False))
        skips = [(p.source, p.target) for p in result.pairs if p.kind == "skip"]
        assert skips == [(0, 2), (1, 3)]
        assert result.world == "camera frame of view 0"
        np.testing.assert_allclose(result.T_world_from_view[0], np.eye(4), atol=1e-9)


class TestUnregisteredPairs:
    @pytest.fixture(scope="class")
    @classmethod
    def views(cls):
        return [*cached_turntable(2, 30), torus_view()]

    def test_keeps_the_largest_aligned_part_with_a_warning(self, views):
        result = align_sequence(views)
        assert result.aligned_views == (0, 1)
        assert any("view 2 could not be aligned" in w for w in result.warnings)
        assert any(w.startswith("pair 1->2 (odometry) not registered") for w in result.warnings)
        assert [p.registered for p in result.pairs] == [True, False]
        assert set(np.unique(result.cloud.view_ids)) == {0, 1}

    def test_the_written_pose_graph_has_node_k_for_view_k(self, tmp_path):
        # The torus first: the optimiser's graph holds views 1 and 2 as its nodes 0 and 1.
        views = [torus_view(), *cached_turntable(2, 30)]
        result = align_sequence(views)
        assert result.aligned_views == (1, 2) and result.pose_graph_views == (1, 2)
        write_outputs(result, views, AlignOutputs(cloud=tmp_path / "c.ply", pose_graph=tmp_path / "g.json"))
        graph = o3d.io.read_pose_graph(str(tmp_path / "g.json"))
        assert len(graph.nodes) == 3
        for k in (1, 2):
            np.testing.assert_allclose(graph.nodes[k].pose, result.T_world_from_view[k], atol=1e-9)
        assert [(e.source_node_id, e.target_node_id) for e in graph.edges] == [(1, 2)]

    def test_a_loop_asked_for_on_two_views_is_reported(self):
        result = align_sequence(cached_turntable(2, 30), AlignOptions(loop=True))
        assert not result.loop_closed and [p.kind for p in result.pairs] == ["odometry"]
        assert any("2 views have none to close" in w for w in result.warnings)

    def test_a_failed_loop_edge_does_not_close_the_loop(self):
        views = [*cached_turntable(3, 30), torus_view()]
        result = align_sequence(views, AlignOptions(loop=True, turntable=None))
        loop = [p for p in result.pairs if p.kind == "loop"]
        assert [(p.source, p.target, p.registered) for p in loop] == [(3, 0, False)]
        assert not result.loop_closed
        closed = align_sequence(views[:3], AlignOptions(loop=True, turntable=None))
        assert closed.loop_closed

    def test_strict_raises(self, views):
        with pytest.raises(RegistrationError, match="view 2 could not be aligned") as error:
            align_sequence(views, AlignOptions(strict=True))
        assert "nothing is kept" in str(error.value) and "keeping" not in str(error.value)

    def test_nothing_registered_raises(self, views):
        with pytest.raises(RegistrationError, match="no pair"):
            align_sequence([views[0], views[2]])


class TestBadInput:
    def test_needs_two_views(self, turntable8):
        with pytest.raises(InputError, match="1 view.s.; at least 2 are needed"):
            align_sequence(turntable8[:1])

    def test_names_a_view_with_too_few_pixels(self, turntable8):
        sparse = turntable8[2]
        depth = np.zeros_like(sparse.depth)
        depth[40, 40:60] = 3.0
        views = [turntable8[0], turntable8[1],
                 View(sparse.image, depth, sparse.normals, sparse.K, sparse.R, sparse.t)]
        with pytest.raises(InputError, match="view 2: only 20 valid depth pixels"):
            align_sequence(views)


class TestOutputs:
    @pytest.fixture(scope="class")
    @classmethod
    def written(cls, tmp_path_factory, aligned8, turntable8):
        folder = tmp_path_factory.mktemp("out")
        outputs = AlignOutputs(cloud=folder / "cloud.ply", poses=folder / "poses.json",
                               pose_graph=folder / "graph.json", preview=folder / "preview.png")
        check_outputs(outputs)
        write_outputs(aligned8[0], turntable8, outputs)
        return folder, outputs, aligned8[0]

    def test_only_the_asked_files(self, written):
        folder, _, _ = written
        assert sorted(p.name for p in folder.iterdir()) == ["cloud.ply", "graph.json",
                                                             "poses.json", "preview.png"]

    def test_binary_ply_readable_by_open3d(self, written):
        folder, _, result = written
        assert b"format binary_little_endian" in (folder / "cloud.ply").read_bytes()[:200]
        cloud = o3d.io.read_point_cloud(str(folder / "cloud.ply"))
        assert len(cloud.points) == len(result.cloud.points)
        np.testing.assert_allclose(np.asarray(cloud.normals), result.cloud.normals, atol=1e-6)
        assert cloud.has_colors()

    def test_ply_holds_single_precision_points_and_byte_colours(self, written):
        folder, _, result = written
        data = (folder / "cloud.ply").read_bytes()
        header, body = data.split(b"end_header\n", 1)
        properties = [line.split()[1:] for line in header.decode().splitlines()
                      if line.startswith("property")]
        assert properties == [["float", name] for name in ("x", "y", "z", "nx", "ny", "nz")] + \
            [["uchar", name] for name in ("red", "green", "blue")]
        record = np.dtype([("xyz", "<f4", 3), ("n", "<f4", 3), ("rgb", "u1", 3)])
        vertices = np.frombuffer(body, record)
        assert len(vertices) == len(result.cloud.points)
        np.testing.assert_allclose(vertices["xyz"], result.cloud.points, rtol=0, atol=1e-6)
        # Colours are voxel means of intensities: rounded to the nearest byte.
        assert np.abs(vertices["rgb"] - 255.0 * result.cloud.colors).max() <= 0.5 + 1e-4

    def test_ply_readable_by_trimesh(self, written):
        folder, _, result = written
        loaded = trimesh.load(folder / "cloud.ply")
        assert isinstance(loaded, trimesh.PointCloud)
        assert len(loaded.vertices) == len(result.cloud.points)
        vertex = loaded.metadata["_ply_raw"]["vertex"]["data"]
        normals = np.stack([vertex["nx"], vertex["ny"], vertex["nz"]], axis=-1).reshape(-1, 3)
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)

    def test_poses_report(self, written):
        folder, _, result = written
        poses = read_poses(folder / "poses.json")
        assert sorted(poses) == list(range(8))
        for k, T in poses.items():
            # 10 significant digits of the matrix's largest entry (io.pointcloud).
            scale = np.abs(result.T_world_from_view[k]).max()
            np.testing.assert_allclose(T, result.T_world_from_view[k], rtol=0, atol=1e-9 * scale)
        report = json.loads((folder / "poses.json").read_text())
        pair = report["pairs"][0]
        assert (pair["source"], pair["target"], pair["kind"]) == (0, 1, "odometry")
        assert {"method", "fitness", "inlier_rmse", "step_deg", "verdict"} <= set(pair)

    def test_open3d_pose_graph(self, written):
        folder, _, result = written
        graph = o3d.io.read_pose_graph(str(folder / "graph.json"))
        assert len(graph.nodes) == 8
        assert result.pose_graph_views == tuple(range(8))
        np.testing.assert_allclose(graph.nodes[3].pose, result.T_world_from_view[3], atol=1e-9)

    def test_preview_png(self, written):
        folder, _, _ = written
        image = cv2.imread(str(folder / "preview.png"))
        assert image.shape[0] > 600 and image.shape[1] >= 960
        assert image.std() > 20

    def test_preview_marks_the_views_left_unaligned(self):
        views = cached_turntable(3, 45)
        T_gt = {k: invert(make_transform(v.R, v.t)) for k, v in enumerate(views)}
        before = {k: T_gt[0] for k in T_gt}

        def legend(after):
            image = preview_image(views, before, after, panel=160)
            return image[-24:]  # the legend strip, R, G, B

        def marked(strip):  # the red of "not aligned"
            return int(((strip[..., 0] > 150) & (strip[..., 1] < 60) & (strip[..., 2] < 60)).sum())

        assert marked(legend(T_gt)) == 0
        assert marked(legend({0: T_gt[0], 1: T_gt[1]})) > 20

    def test_mesh_output(self, tmp_path):
        views = cached_turntable(4, 90)
        calls = []
        result = align_sequence(views, AlignOptions(mesh=MeshOptions(depth=6)),
                                pose_estimator=gt_estimator, progress=lambda *call: calls.append(call))
        # The Poisson reconstruction takes seconds: it has a stage of its own, after fusion.
        assert [c[0] for c in calls][-3:] == ["fuse", "mesh", "mesh"]
        outputs = AlignOutputs(cloud=tmp_path / "c.ply", mesh=tmp_path / "m.ply")
        write_outputs(result, views, outputs)
        mesh = trimesh.load(tmp_path / "m.ply")
        assert len(mesh.faces) == len(result.mesh.triangles) > 0

    def test_mesh_output_needs_a_mesh(self, tmp_path, aligned8, turntable8):
        with pytest.raises(ValueError, match="AlignOptions.mesh"):
            write_outputs(aligned8[0], turntable8,
                          AlignOutputs(cloud=tmp_path / "c.ply", mesh=tmp_path / "m.ply"))
        assert list(tmp_path.iterdir()) == []

    def test_failed_write_leaves_nothing(self, tmp_path, aligned8, turntable8, monkeypatch):
        def broken(path, *args, **kwargs):
            with open(path, "wb") as f:
                f.write(b"ply\npartial")
            raise OSError("disk full")

        monkeypatch.setattr(o3d.t.io, "write_point_cloud", broken)
        with pytest.raises(OutputError, match="cloud.ply: could not be written: disk full"):
            write_outputs(aligned8[0], turntable8, AlignOutputs(cloud=tmp_path / "cloud.ply"))
        assert list(tmp_path.iterdir()) == []


class TestCheckOutputs:
    def test_missing_folder(self, tmp_path):
        with pytest.raises(InputError, match="does not exist"):
            check_outputs(AlignOutputs(cloud=tmp_path / "nope" / "c.ply"))

    def test_would_overwrite_an_input(self, tmp_path):
        source = tmp_path / "depth0.png"
        source.write_bytes(b"x")
        with pytest.raises(InputError, match="overwrite an input"):
            check_outputs(AlignOutputs(cloud=tmp_path / "c.ply", preview=source), [source])

    def test_same_path_twice(self, tmp_path):
        with pytest.raises(InputError, match="c.ply: is given as two outputs"):
            check_outputs(AlignOutputs(cloud=tmp_path / "c.ply", mesh=tmp_path / "c.ply"))

    @pytest.mark.parametrize("name", ["depth3.png", "data12.json", "image9.json", "data10.png",
                                      "sequence.json", "object.ply"])
    def test_a_name_the_input_folder_would_read(self, tmp_path, name):
        source = tmp_path / "depth0.png"
        source.write_bytes(b"x")
        with pytest.raises(InputError, match="read as input"):
            check_outputs(AlignOutputs(cloud=tmp_path / "c.ply", preview=tmp_path / name), [source])
        # Elsewhere, or under another name, the same output is fine.
        (tmp_path / "out").mkdir()
        check_outputs(AlignOutputs(cloud=tmp_path / "out" / name), [source])
        check_outputs(AlignOutputs(cloud=tmp_path / "fused.ply"), [source])


def test_a_loop_is_closed_only_by_a_kept_loop_edge_that_closes_a_cycle():
    @dataclasses.dataclass
    class Pair:
        source: int
        target: int
        kind: str = "odometry"
        registered: bool = True
        pruned: bool = False

    chain = [Pair(0, 1), Pair(1, 2), Pair(2, 3)]
    assert loop_is_closed(chain + [Pair(3, 0, "loop")], range(4))
    assert not loop_is_closed(chain, range(4))
    assert not loop_is_closed(chain + [Pair(3, 0, "loop", pruned=True)], range(4))
    # The chain broken at 1->2: the loop edge only extends 2->3 to 0->1.
    broken = [chain[0], Pair(1, 2, registered=False), chain[2], Pair(3, 0, "loop")]
    assert not loop_is_closed(broken, range(4))
    # Views 1, 2 left out: the loop edge 3->0 joins nothing else.
    assert not loop_is_closed(chain + [Pair(3, 0, "loop")], (0, 3))


def test_a_pair_that_no_turntable_makes_fails_and_one_out_of_order_stays():
    from scanalign.geometry.transforms import axis_angle_to_matrix
    from scanalign.pipeline import _off_turntable
    from scanalign.register.icp import IcpResult
    from scanalign.register.pair import Candidate, PairResult
    from scanalign.register.verdict import Verdict
    from scanalign.turntable import TurntableOptions, common_step

    def turn(angle_deg, axis=(0.0, 1.0, 0.0)):
        return make_transform(axis_angle_to_matrix(np.asarray(axis), np.radians(angle_deg)), np.zeros(3))

    def passed(T):
        icp = IcpResult(T, 0.9, 0.01, 0.02, lambda: np.eye(6))
        return PairResult((Candidate("net", T, icp, Verdict(0.9, 0.3, 0.0, None, None, ())),), False)

    poses = {(0, 1): turn(45.0), (1, 2): turn(-20.0) @ turn(60.0, (1.0, 0.0, 0.0)),
             (2, 3): turn(-90.0), (3, 4): turn(45.0), (4, 5): turn(45.0)}
    pairs = [((s, t, "odometry"), passed(T)) for (s, t), T in poses.items()]
    step = common_step([turn(45.0)] * 3, 1.0)
    checked = dict(_off_turntable(pairs, step, TurntableOptions()))
    off = checked[(1, 2, "odometry")]
    assert not off.ok and "from any whole number of 45.0° turntable steps" in off.best.verdict.summary
    # Two steps backwards: views out of order, registered right; warned of, not failed.
    assert all(checked[(s, t, "odometry")].ok for s, t in poses if (s, t) != (1, 2))
    assert _off_turntable(pairs, None, TurntableOptions()) == pairs   # no step: nothing to judge by


def test_views_that_did_not_move_are_warned_of():
    views = cached_turntable(8, 45.0)
    result = align_sequence([views[0], views[0], views[1], views[2]], pose_estimator=gt_estimator)
    still = [w for w in result.warnings if "the same view twice" in w]
    assert [w.split(" moved ")[0] for w in still] == ["pair 0->1"]
