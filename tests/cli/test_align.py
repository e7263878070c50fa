"""`scanalign align` through the CLI: outputs, and every bad input (exit 2, nothing written)."""

import dataclasses
import json

import numpy as np
import open3d as o3d
import pytest
import torch
import trimesh
from typer.testing import CliRunner

from scanalign.cli.main import app
from scanalign.geometry.transforms import invert, make_transform, rotation_error_deg
from scanalign.io.views import write_view
from scanalign.net.flow2pose import Flow2PoseNet
from scanalign.net.weights import save_weights
from tests.register.scenes import cached_turntable, in_a_room
from tests.train.conftest import TINY_FLOW, TINY_POSE

runner = CliRunner()


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    folder = tmp_path_factory.mktemp("seq")
    for k, view in enumerate(cached_turntable(8, 45.0)):
        write_view(folder, k, view)
    return folder


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory):
    path = tmp_path_factory.mktemp("weights") / "tiny.safetensors"
    save_weights(Flow2PoseNet(TINY_FLOW, TINY_POSE), path, {"size": "64x48"})
    return path


def _align(*args):
    return runner.invoke(app, ["align", *map(str, args)])


def test_classical_align_writes_cloud_poses_and_preview(sequence, tmp_path):
    out = tmp_path / "cloud.ply"
    result = _align(sequence, "-o", out, "--pose", "none", "--poses", tmp_path / "poses.json",
                    "--preview", tmp_path / "preview.png")
    assert result.exit_code == 0, result.output
    assert "aligned 8/8 views" in result.output
    cloud = o3d.io.read_point_cloud(str(out))
    assert len(cloud.points) > 1000 and cloud.has_normals()
    assert len(trimesh.load(out).vertices) == len(cloud.points)
    poses = json.loads((tmp_path / "poses.json").read_text())
    assert poses["world"] == "ground-truth frame of view 0"
    for entry, view in zip(poses["views"], cached_turntable(8, 45.0), strict=True):
        T_world_from_view = np.array(entry["T_world_from_view"])
        T_gt = invert(make_transform(view.R, view.t))
        assert rotation_error_deg(T_world_from_view[:3, :3], T_gt[:3, :3]) < 1.0
    assert (tmp_path / "preview.png").stat().st_size > 10_000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.ply", "poses.json", "preview.png"]
    made_by = poses["provenance"]
    assert made_by["pose"] == "none" and made_by["weights"] is None
    assert made_by["refine_weights"] is None
    assert made_by["view_files"] == [f"depth{k}.png" for k in range(8)]


def test_the_poses_report_names_the_weights_it_used(sequence, tmp_path, tiny_weights):
    from scanalign.net.weights import weights_sha256

    result = _align(sequence, "-o", tmp_path / "c.ply", "--weights", tiny_weights, "--poses",
                    tmp_path / "poses.json", "--no-joint")
    assert result.exit_code == 0, result.output
    made_by = json.loads((tmp_path / "poses.json").read_text())["provenance"]
    assert made_by["weights"] == str(tiny_weights)
    assert made_by["weights_sha256"] == weights_sha256(tiny_weights)
    assert (made_by["pose"], made_by["joint"], made_by["input"]) == ("best", False, str(sequence))
    # Other weights than the shipped ones refine with themselves.
    assert made_by["refine_weights"] == str(tiny_weights)
    assert made_by["refine_weights_sha256"] == weights_sha256(tiny_weights)


def test_the_poses_report_names_the_refinement_weights_only_where_a_refined_pose_was_asked_for(
        sequence, tmp_path, tiny_weights, monkeypatch):
    from scanalign.net.weights import weights_sha256
    from scanalign.register.network import REFINE_WEIGHTS_ENV

    other = tmp_path / "other.safetensors"
    torch.manual_seed(1)
    save_weights(Flow2PoseNet(TINY_FLOW, TINY_POSE), other, {"size": "64x48"})
    monkeypatch.setenv(REFINE_WEIGHTS_ENV, str(other))
    made_by = {}
    for pose in ("best", "procrustes"):
        report = tmp_path / f"{pose}.json"
        result = _align(sequence, "-o", tmp_path / f"{pose}.ply", "--weights", tiny_weights,
                        "--pose", pose, "--poses", report, "--no-joint")
        assert result.exit_code == 0, result.output
        made_by[pose] = json.loads(report.read_text())["provenance"]
    assert made_by["best"]["refine_weights"] == str(other)
    assert made_by["best"]["refine_weights_sha256"] == weights_sha256(other) != weights_sha256(tiny_weights)
    assert made_by["procrustes"]["refine_weights"] is None
    assert made_by["procrustes"]["refine_weights_sha256"] is None


def test_network_weights_are_used_when_given(sequence, tmp_path, tiny_weights):
    result = _align(sequence, "-o", tmp_path / "c.ply", "--weights", tiny_weights)
    assert result.exit_code == 0, result.output
    assert (tmp_path / "c.ply").is_file()


def test_the_refined_pose_starts_icp_when_asked_for(sequence, tmp_path, tiny_weights):
    result = _align(sequence, "-o", tmp_path / "c.ply", "--weights", tiny_weights,
                    "--pose", "refined", "--poses", tmp_path / "poses.json")
    assert result.exit_code == 0, result.output
    methods = {p["method"] for p in json.loads((tmp_path / "poses.json").read_text())["pairs"]}
    # Each pair starts from the refined pose; FPFH + RANSAC only where that fails.
    assert methods & {"net-refined", "fpfh"} and methods <= {"net-refined", "fpfh", "turntable",
                                                           "turntable-fixed", "chain"}


def test_joint_refinement_can_be_turned_off(sequence, tmp_path):
    runs = {}
    for name, flag in (("on", "--joint"), ("off", "--no-joint")):
        result = _align(sequence, "-o", tmp_path / f"{name}.ply", "--pose", "none", flag,
                        "--poses", tmp_path / f"{name}.json")
        assert result.exit_code == 0, result.output
        views = json.loads((tmp_path / f"{name}.json").read_text())["views"]
        runs[name] = (result.output, np.array([v["T_world_from_view"] for v in views]))
    assert "joint refinement off" in runs["off"][0]
    assert "joint refinement largest turn" in runs["on"][0]
    assert np.abs(runs["on"][1] - runs["off"][1]).max() > 1e-6


def _expect_refusal(result, message, tmp_path):
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output


def test_a_pair_dataset_is_named_as_one(tmp_path):
    (tmp_path / "data" / "train").mkdir(parents=True)
    _expect_refusal(_align(tmp_path / "data", "-o", tmp_path / "c.ply", "--pose", "none"),
                    "is a pair dataset (train/, test/); align takes a sequence", tmp_path)


def test_fewer_than_two_views(tmp_path):
    folder = tmp_path / "one"
    folder.mkdir()
    write_view(folder, 0, cached_turntable(8, 45.0)[0])
    _expect_refusal(_align(folder, "-o", tmp_path / "c.ply", "--pose", "none"),
                    f"{folder}: holds 1 view(s); at least 2 are needed", tmp_path)
    assert not (tmp_path / "c.ply").exists()


def test_output_folder_missing(sequence, tmp_path):
    _expect_refusal(_align(sequence, "-o", tmp_path / "nope" / "c.ply", "--pose", "none"),
                    "does not exist", tmp_path)
    (tmp_path / "afile").write_text("")
    _expect_refusal(_align(sequence, "-o", tmp_path / "c.ply", "--preview", tmp_path / "afile" / "p.png",
                           "--pose", "none"),
                    f"folder {tmp_path / 'afile'} is a file, not a folder", tmp_path)


def test_output_would_overwrite_an_input(sequence):
    _expect_refusal(_align(sequence, "-o", sequence / "depth0.png", "--pose", "none"),
                    "must end in .ply", None)
    target = sequence / "fake.ply"
    target.write_bytes(b"")
    try:
        _expect_refusal(_align(sequence, "-o", target, "--pose", "none"), "overwrite an input", None)
        assert target.read_bytes() == b""
    finally:
        target.unlink()


def test_output_named_like_an_input_file_in_the_input_folder(sequence, tmp_path):
    # image8.png would not overwrite anything, but would make the folder hold a broken view 8.
    _expect_refusal(_align(sequence, "-o", tmp_path / "c.ply", "--pose", "none",
                           "--preview", sequence / "image8.png"), "read as input", tmp_path)
    assert not (sequence / "image8.png").exists() and not (tmp_path / "c.ply").exists()


def test_the_same_output_twice_is_named(sequence, tmp_path):
    out = tmp_path / "c.ply"
    _expect_refusal(_align(sequence, "-o", out, "--mesh", out, "--pose", "none"),
                    f"{out}: is given as two outputs", tmp_path)


@pytest.mark.parametrize("option, value", [("--voxel", "-1"), ("--voxel", "0"), ("--voxel", "nan"),
                                           ("--voxel", "inf"), ("--depth-scale", "-5"),
                                           ("--depth-scale", "inf")])
def test_bad_numbers(sequence, tmp_path, option, value):
    _expect_refusal(_align(sequence, "-o", tmp_path / "c.ply", "--pose", "none", option, value),
                    f"{option} {float(value)}: must be positive", tmp_path)
    assert not (tmp_path / "c.ply").exists()


def test_no_deterministic_is_recorded_and_deterministic_is_the_default(sequence, tmp_path):
    for flag, expected in ((None, True), ("--no-deterministic", False)):
        report = tmp_path / f"{expected}.json"
        args = [sequence, "-o", tmp_path / f"{expected}.ply", "--pose", "none", "--poses", report]
        result = _align(*args, *([flag] if flag else []))
        assert result.exit_code == 0, result.output
        assert "aligned 8/8 views" in result.output
        assert json.loads(report.read_text())["provenance"]["deterministic"] is expected


def test_threads_set_the_network_threads_and_a_negative_count_is_refused(sequence, tmp_path,
                                                                           tiny_weights):
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        result = _align(sequence, "-o", tmp_path / "c.ply", "--weights", tiny_weights,
                        "--threads", "1", "--poses", tmp_path / "c.json")
        assert result.exit_code == 0, result.output
        assert torch.get_num_threads() == 1
        # The network's last bits depend on it: the report says what it was.
        assert json.loads((tmp_path / "c.json").read_text())["provenance"]["threads"] == 1
    finally:
        torch.set_num_threads(before)
    (tmp_path / "c.ply").unlink()
    _expect_refusal(_align(sequence, "-o", tmp_path / "c.ply", "--threads", "-1"),
                    "--threads -1: must be 0 (one per core) or more", tmp_path)


def test_more_threads_than_cores_are_warned_of(sequence, tmp_path, monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    before = torch.get_num_threads()
    try:
        result = _align(sequence, "-o", tmp_path / "c.ply", "--pose", "none", "--threads", "64")
    finally:
        torch.set_num_threads(before)
    assert result.exit_code == 0, result.output
    assert "--threads 64: more than the 2 cores" in result.output


def test_depth_scale_is_refused_for_a_sequence_folder(sequence, tmp_path):
    # A sequence's depth is in its data JSONs' units: the option would do nothing.
    _expect_refusal(_align(sequence, "-o", tmp_path / "c.ply", "--pose", "none",
                           "--depth-scale", "5000"), "applies to RGB-D recordings", tmp_path)


def test_a_voxel_coarser_than_the_object_is_warned_about(sequence, tmp_path):
    result = _align(sequence, "-o", tmp_path / "c.ply", "--pose", "none", "--voxel", "5")
    assert result.exit_code == 0, result.output
    assert "of the object's size" in result.output and "keeps only" in result.output


def test_views_of_different_sizes(sequence, tmp_path):
    import shutil
    folder = tmp_path / "mixed"
    shutil.copytree(sequence, folder)
    write_view(folder, 6, cached_turntable(6, 60.0, width=64, height=48)[0])
    _expect_refusal(_align(folder, "-o", tmp_path / "c.ply", "--pose", "none"), "differs from view 0",
                    tmp_path)


def test_view_with_too_few_valid_pixels(sequence, tmp_path):
    import shutil
    folder = tmp_path / "sparse"
    shutil.copytree(sequence, folder)
    view = cached_turntable(8, 45.0)[2]
    depth = np.zeros_like(view.depth)
    depth[40, 40:45] = view.depth[view.mask][:5]
    # A copy: the cached views are shared with other tests.
    write_view(folder, 2, dataclasses.replace(view, depth=depth))
    _expect_refusal(_align(folder, "-o", tmp_path / "c.ply", "--pose", "none"),
                    f"{folder / 'depth2.png'}: only 5 valid depth pixels", tmp_path)
    assert not (tmp_path / "c.ply").exists()


def test_missing_weights_file(sequence, tmp_path):
    _expect_refusal(_align(sequence, "-o", tmp_path / "c.ply", "--weights", tmp_path / "no.safetensors"),
                    "no.safetensors", tmp_path)


def test_weights_of_another_kind(sequence, tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not weights at all")
    _expect_refusal(_align(sequence, "-o", tmp_path / "c.ply", "--weights", bad), "bad.safetensors",
                    tmp_path)


def test_weights_folder(sequence, tmp_path):
    _expect_refusal(_align(sequence, "-o", tmp_path / "c.ply", "--weights", tmp_path),
                    "is a folder, not a weights file", tmp_path)


def test_weights_with_nan(sequence, tmp_path):
    model = Flow2PoseNet(TINY_FLOW, TINY_POSE)
    with torch.no_grad():
        next(model.parameters()).fill_(float("nan"))
    bad = tmp_path / "nan.safetensors"
    save_weights(model, bad, {"size": "64x48"})
    _expect_refusal(_align(sequence, "-o", tmp_path / "c.ply", "--weights", bad),
                    f"{bad}: non-finite values", tmp_path)
    assert not (tmp_path / "c.ply").exists()


@pytest.fixture(scope="module")
def room_sequence(tmp_path_factory):
    """The 8 x 45 sequence as a real recording would see it: on a table, before a wall."""
    folder = tmp_path_factory.mktemp("room")
    for k, view in enumerate(cached_turntable(8, 45.0)):
        write_view(folder, k, in_a_room(view))
    return folder


def test_depth_range_and_remove_plane_cut_away_the_room(room_sequence, tmp_path):
    out, report = tmp_path / "c.ply", tmp_path / "poses.json"
    result = _align(room_sequence, "-o", out, "--pose", "none", "--poses", report,
                    "--depth-range", ":5", "--remove-plane")
    assert result.exit_code == 0, result.output
    assert "aligned 8/8 views" in result.output
    # The fused cloud is the blob's alone: nothing of the table or the wall is left.
    points = np.asarray(o3d.io.read_point_cloud(str(out)).points)
    assert np.abs(points).max() < 2.0 and len(points) > 1000  # the world: the blob's frame
    poses = json.loads(report.read_text())
    assert poses["provenance"]["depth_range"] == [None, 5.0]
    assert poses["provenance"]["remove_plane"] is True


@pytest.mark.parametrize("value, problem", [("0.8:0.3", "near 0.8 must be below far 0.3"),
                                            ("200:100", "near 200.0 must be below far 100.0"),
                                            ("0.5", "not NEAR:FAR"), (":", "not NEAR:FAR"),
                                            ("a:1", "could not convert"),
                                            ("-1:2", "near -1.0: must be a distance of 0 or more")])
def test_a_depth_range_that_is_not_one_is_refused(sequence, tmp_path, value, problem):
    _expect_refusal(_align(sequence, "-o", tmp_path / "c.ply", "--pose", "none",
                           "--depth-range", value), f"--depth-range {value}: {problem}", tmp_path)


def test_a_depth_range_that_leaves_a_view_too_little_is_named(sequence, tmp_path):
    _expect_refusal(_align(sequence, "-o", tmp_path / "c.ply", "--pose", "none",
                           "--depth-range", ":1"),
                    f"{sequence / 'depth0.png'}: only 0 valid depth pixels within --depth-range",
                    tmp_path)


def test_a_full_disk_while_writing_leaves_no_output(sequence, tmp_path, monkeypatch):
    # The cloud is written first; the poses report, written next, finds the disk full.
    import errno

    import scanalign.io.atomic as atomic

    real = atomic.write_bytes

    def full_for_json(target, data):
        if str(target).endswith(".json"):
            with atomic.atomic_path(target):
                raise OSError(errno.ENOSPC, "No space left on device")
        real(target, data)

    monkeypatch.setattr(atomic, "write_bytes", full_for_json)
    result = _align(sequence, "-o", tmp_path / "c.ply", "--pose", "none", "--poses", tmp_path / "p.json",
                    "--preview", tmp_path / "v.png")
    _expect_refusal(result, f"{tmp_path / 'p.json'}: could not be written: No space left on device", tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_weights_given_with_pose_none_are_said_to_be_unused(sequence, tmp_path, tiny_weights):
    result = _align(sequence, "-o", tmp_path / "c.ply", "--pose", "none", "--weights", tiny_weights,
                    "--poses", tmp_path / "p.json")
    assert result.exit_code == 0, result.output
    printed = " ".join(result.output.split())
    assert f"{tiny_weights}: not used: --pose none aligns without the network" in printed
    assert json.loads((tmp_path / "p.json").read_text())["provenance"]["weights"] is None
