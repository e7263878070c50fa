"""evaluate_sequence on a tiny rendered turntable: align's result against the truth."""

import dataclasses
import json

import numpy as np
import pytest

from scanalign.errors import InputError
from scanalign.evaluate.sequences import (
    evaluate_poses,
    evaluate_sequence,
    gt_world_poses,
    measure_alignment,
)
from scanalign.geometry.transforms import axis_angle_to_matrix, invert, make_transform
from scanalign.io.pointcloud import write_poses
from scanalign.io.sequence import read_sequence
from scanalign.pipeline import align_sequence
from scanalign.register.network import NetworkHypotheses, NetworkPoseEstimator
from tests.conftest import sphere_view
from tests.evaluate.conftest import copy_without_pose


def test_aligned_turntable(sequence_evaluation):
    e = sequence_evaluation
    assert e.n_views == 4 and e.aligned_views == (0, 1, 2, 3) and e.loop_closed
    assert [(p.source, p.target, p.kind) for p in e.pairs][:3] == [(0, 1, "odometry"),
                                                                  (1, 2, "odometry"),
                                                                  (2, 3, "odometry")]
    assert all(p.errors.rre_deg < 2.0 for p in e.pairs if p.registered)
    assert e.trajectory.rotation_rmse_deg < 2.0 and e.trajectory.translation_rmse_pct < 2.0
    assert e.drift.before is not None and e.drift.after.rre_deg < 2.0
    assert e.surface.median_pct < 1.0 and e.surface.p90_pct >= e.surface.median_pct
    assert e.estimator.startswith("network")


def test_a_world_off_by_a_rigid_motion_is_aligned_first(turntable):
    """The fused cloud and poses in another world frame give the same figures."""
    sequence = read_sequence(turntable)
    result = align_sequence(sequence.views)
    A = make_transform(axis_angle_to_matrix(np.array([0.3, 1.0, 0.2]), 0.8), [0.5, -0.2, 1.0])
    cloud = dataclasses.replace(result.cloud, points=result.cloud.points @ A[:3, :3].T + A[:3, 3])
    moved = dataclasses.replace(result, cloud=cloud, T_world_from_view={
        k: A @ T for k, T in result.T_world_from_view.items()})
    base = measure_alignment(sequence, result, "x", 0)
    other = measure_alignment(sequence, moved, "x", 0)
    assert other.trajectory.rotation_rmse_deg == pytest.approx(base.trajectory.rotation_rmse_deg, abs=1e-3)
    assert other.surface.median == pytest.approx(base.surface.median, rel=1e-2, abs=1e-5)


def test_gt_world_poses_follow_the_format():
    R = axis_angle_to_matrix(np.array([0, 0, 1.0]), 0.5)
    view = dataclasses.replace(sphere_view(), R=R, t=np.array([1.0, 2, 3]))
    T = gt_world_poses([view])[0]
    assert T == pytest.approx(invert(make_transform(R, [1.0, 2, 3])))


def test_missing_ground_truth_names_the_file(turntable, tmp_path):
    folder = copy_without_pose(turntable, tmp_path / "seq", 2)
    with pytest.raises(InputError, match=r"seq/data2.json: has no ground-truth pose"):
        evaluate_sequence(folder)


def test_a_sequence_that_does_not_align_is_a_counted_failure(turntable, monkeypatch):
    import scanalign.evaluate.sequences as sequences
    from scanalign.errors import RegistrationError
    from scanalign.evaluate.report import pipelines_table, sequences_table

    def nothing_aligns(*args, **kwargs):
        raise RegistrationError("no pair of views could be registered")

    monkeypatch.setattr(sequences, "align_sequence", nothing_aligns)
    failed = sequences.evaluate_sequence(turntable, classical=True)
    assert failed.aligned_views == () and "no pair of views" in failed.warnings[-1]
    row = pipelines_table([failed]).rows[0]
    assert row[3] == f"0/{failed.n_views}" and row[4] == "0/1"
    assert sequences_table([failed]).rows[0][2] == f"0/{failed.n_views}"


def test_the_classical_pipeline_runs_without_scanalign_stages_unless_asked(turntable, monkeypatch):
    import scanalign.evaluate.sequences as sequences
    from scanalign.errors import RegistrationError

    seen = []

    def record_options(views, options, *args):
        seen.append((options.turntable, options.joint))
        raise RegistrationError("stop here")

    monkeypatch.setattr(sequences, "align_sequence", record_options)
    plain = sequences.evaluate_sequence(turntable, classical=True)
    ablation = sequences.evaluate_sequence(turntable, classical=True, scanalign_stages=True)
    assert seen[0] == (None, None)
    assert None not in seen[1]
    assert plain.estimator != ablation.estimator


def test_the_network_without_joint_refinement_is_named_so(turntable, tiny_weights, monkeypatch):
    import scanalign.evaluate.sequences as sequences
    from scanalign.errors import RegistrationError

    def stop(views, options, *args):
        raise RegistrationError("stop here")

    monkeypatch.setattr(sequences, "align_sequence", stop)
    default = sequences.evaluate_sequence(turntable, tiny_weights)
    options = dataclasses.replace(sequences.default_options(), joint=None)
    ablation = sequences.evaluate_sequence(turntable, tiny_weights, options=options)
    assert sequences.is_default_network(default.estimator)
    assert ablation.estimator == f"{default.estimator}, without joint refinement"
    assert not sequences.is_default_network(ablation.estimator)


def _align_report(turntable, tiny_weights, out):
    """What `align --poses` writes for the turntable, with the tiny network."""
    views = read_sequence(turntable).views
    result = align_sequence(views, pose_estimator=NetworkHypotheses(NetworkPoseEstimator(tiny_weights)))
    write_poses(out, result.n_views, result.T_world_from_view, result.pairs, result.world)
    return result


def test_a_poses_report_scores_as_the_alignment_that_wrote_it(turntable, tiny_weights, tmp_path):
    result = _align_report(turntable, tiny_weights, tmp_path / "poses.json")
    direct = measure_alignment(read_sequence(turntable), result, "network", seed=0)
    scored = evaluate_poses(turntable, tmp_path / "poses.json")
    assert scored.warnings == ()  # a report that records no depth checksums is not doubted
    assert scored.aligned_views == direct.aligned_views and scored.loop_closed == direct.loop_closed
    assert scored.trajectory.rotation_rmse_deg == pytest.approx(direct.trajectory.rotation_rmse_deg, abs=1e-6)
    assert scored.surface.median_pct == pytest.approx(direct.surface.median_pct, rel=1e-3)
    assert [p.errors.rre_deg for p in scored.pairs] == pytest.approx([p.errors.rre_deg for p in direct.pairs])
    assert scored.trajectory_chained is None and scored.drift.before is None
    # One view turned by 5 degrees: the report's figures say so.
    report = json.loads((tmp_path / "poses.json").read_text())
    T = np.array(report["views"][2]["T_world_from_view"])
    report["views"][2]["T_world_from_view"] = (T @ make_transform(
        axis_angle_to_matrix(np.array([0.0, 1.0, 0.0]), np.radians(5.0)), np.zeros(3))).tolist()
    (tmp_path / "turned.json").write_text(json.dumps(report))
    turned = evaluate_poses(turntable, tmp_path / "turned.json")
    assert turned.trajectory.rotation_rmse_deg > 1.0 > direct.trajectory.rotation_rmse_deg
    assert turned.surface.median_pct > direct.surface.median_pct
    # Another tool's report with the poses only: scored without pair figures.
    del report["pairs"]
    (tmp_path / "bare.json").write_text(json.dumps(report))
    bare = evaluate_poses(turntable, tmp_path / "bare.json")
    assert bare.pairs == () and not bare.loop_closed
    assert bare.trajectory.rotation_rmse_deg == pytest.approx(turned.trajectory.rotation_rmse_deg)


def test_a_poses_report_of_another_sequence_is_refused(turntable, tiny_weights, tmp_path):
    _align_report(turntable, tiny_weights, tmp_path / "poses.json")
    report = json.loads((tmp_path / "poses.json").read_text())
    report["views"] = report["views"][:3]
    (tmp_path / "short.json").write_text(json.dumps(report))
    with pytest.raises(InputError, match="short.json: a report of 3 views, and .* holds 4"):
        evaluate_poses(turntable, tmp_path / "short.json")
    stray = json.loads((tmp_path / "poses.json").read_text())
    stray["pairs"][0]["target"] = 7
    (tmp_path / "stray.json").write_text(json.dumps(stray))
    with pytest.raises(InputError, match="stray.json: pair 0->7 names a view beyond the 4"):
        evaluate_poses(turntable, tmp_path / "stray.json")
    nothing = json.loads((tmp_path / "poses.json").read_text())
    for entry in nothing["views"]:
        entry["T_world_from_view"] = None
    (tmp_path / "nothing.json").write_text(json.dumps(nothing))
    with pytest.raises(InputError, match="nothing.json: aligns no view"):
        evaluate_poses(turntable, tmp_path / "nothing.json")
    (tmp_path / "broken.json").write_text('{"views": [{"view": 0, "T_world_from_view": [[1, 0]]}]}')
    with pytest.raises(InputError, match=r"broken.json: view 0: the transform has shape \(1, 2\), not 4x4"):
        evaluate_poses(turntable, tmp_path / "broken.json")


@pytest.mark.parametrize("damage, message", [
    (lambda r: r["views"][0]["T_world_from_view"][0].__setitem__(0, 2.0),
     "view 0: the transform is not rigid"),
    (lambda r: r["views"][1]["T_world_from_view"][0].__setitem__(3, float("nan")),
     "view 1: the transform holds NaN or infinity"),
    (lambda r: r["views"][1].__setitem__("view", 0), r"views\[1\]: view 0 appears twice"),
    (lambda r: r["views"][1].__setitem__("view", 9), r"views\[1\]: view 9 is not a number from 0 to 3"),
    (lambda r: r["views"][2].pop("view"), r"views\[2\]: expected an object with 'view'"),
    (lambda r: r.pop("views"), "not a poses report \\(no 'views' list\\)"),
    (lambda r: r["pairs"][0]["T_target_from_source"][1].__setitem__(1, 3.0),
     "pair 0->1: the transform is not rigid"),
    (lambda r: r["pairs"][0].pop("kind"), r"pairs\[0\]: kind is missing or of the wrong type"),
    (lambda r: r["pairs"][0].__setitem__("registered", "false"),
     r"pairs\[0\]: registered is missing or of the wrong type"),
    (lambda r: r["pairs"][0].__setitem__("source", 1.7), r"pairs\[0\]: source is missing"),
    (lambda r: r.__setitem__("pairs", None), "'pairs' is not a list"),
    (lambda r: r["provenance"].__setitem__("view_sha256", None), "provenance: view_sha256 is not a list"),
])
def test_a_damaged_poses_report_is_named_with_its_entry_and_fault(turntable, tiny_weights, tmp_path,
                                                                 damage, message):
    _align_report(turntable, tiny_weights, tmp_path / "poses.json")
    report = json.loads((tmp_path / "poses.json").read_text())
    damage(report)
    (tmp_path / "damaged.json").write_text(json.dumps(report))
    with pytest.raises(InputError, match=f"damaged.json: {message}"):
        evaluate_poses(turntable, tmp_path / "damaged.json")


def test_a_poses_report_that_is_not_an_object_is_refused(turntable, tmp_path):
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(InputError, match="list.json: expected a JSON object"):
        evaluate_poses(turntable, tmp_path / "list.json")


def test_missing_weights_are_an_error_not_another_pipeline(turntable, tmp_path, monkeypatch):
    monkeypatch.setenv("SCANALIGN_WEIGHTS", str(tmp_path / "none.safetensors"))
    with pytest.raises(InputError, match=r"none.safetensors \(from \$SCANALIGN_WEIGHTS\): no such weights"):
        evaluate_sequence(turntable)
