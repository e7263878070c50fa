"""Turntable sequences: poses are ground truth, the mesh is where the depth says."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
import trimesh
from typer.testing import CliRunner

from scanalign.cli.main import app
from scanalign.errors import InputError
from scanalign.geometry.transforms import relative_pose, rotation_angle_deg
from scanalign.io.views import list_view_ids, read_view, write_view
from scanalign.synth.sequence import render_sequence


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("seq") / "turntable"
    return render_sequence(out, 4, 30.0, "knot-03", "inconsistent", (64, 48), seed=2)


def test_views_lie_on_the_world_mesh(sequence):
    mesh = trimesh.load(sequence / "object.ply", force="mesh")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    assert list_view_ids(sequence) == [0, 1, 2, 3]
    for k in range(4):
        view = read_view(sequence, k)
        world = (view.points() - view.t) @ view.R  # X_world = R^T (X_cam - t)
        dist = scene.compute_distance(o3d.core.Tensor(world.astype(np.float32))).numpy()
        assert np.quantile(dist, 0.99) < 1e-4


def test_turntable_steps_and_moving_light(sequence):
    views = [read_view(sequence, k) for k in range(4)]
    for k in range(3):
        T = relative_pose(views[k].R, views[k].t, views[k + 1].R, views[k + 1].t)
        assert np.isclose(rotation_angle_deg(T[:3, :3]), 30.0, atol=1e-4)
    # in the object's frame the camera circles the vertical axis at a fixed height
    c0, c1 = (-(v.R.T @ v.t) for v in views[:2])
    assert np.isclose(c0[2], c1[2])
    turn = np.degrees(np.arctan2(c0[1], c0[0]) - np.arctan2(c1[1], c1[0])) % 360
    assert np.isclose(min(turn, 360 - turn), 30.0, atol=1e-4)
    assert not np.allclose(views[0].light_pos, views[1].light_pos)  # light stays with camera
    meta = json.loads((sequence / "sequence.json").read_text())
    assert meta["object"] == "knot-03" and meta["views"] == 4


def test_refuses_a_folder_in_use_and_bad_arguments(sequence, tmp_path):
    with pytest.raises(InputError, match="not empty"):
        render_sequence(sequence, 4, 30.0, "knot-03")
    with pytest.raises(InputError, match="light"):
        render_sequence(tmp_path / "s", 4, 30.0, 0, light="mixed")
    with pytest.raises(InputError, match="2 views"):
        render_sequence(tmp_path / "s", 1, 30.0, 0)


def test_cli_sequence(tmp_path):
    result = CliRunner().invoke(app, ["synth", str(tmp_path / "s"), "--sequence", "3", "--step",
                                      "40", "--size", "32x24", "--object", "rock-03"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "s/object.ply").is_file() and (tmp_path / "s/image2.png").is_file()
    result = CliRunner().invoke(app, ["synth", str(tmp_path / "t"), "--sequence", "3",
                                      "--object", "rock-00"])  # a train object, not in test
    assert result.exit_code == 2 and "rock-00" in result.output


def test_an_interrupted_sequence_leaves_nothing(tmp_path, monkeypatch):
    from scanalign.synth import sequence as module

    def interrupted(folder, k, view):
        if k == 1:
            raise KeyboardInterrupt
        write_view(folder, k, view)

    monkeypatch.setattr(module, "write_view", interrupted)
    with pytest.raises(KeyboardInterrupt):
        render_sequence(tmp_path / "s", 3, 40.0, "rock-03", size=(32, 24))
    assert list(tmp_path.iterdir()) == []


def test_a_sequence_reports_its_views_as_it_renders(tmp_path):
    seen = []
    render_sequence(tmp_path / "s", 3, 40.0, "rock-03", size=(32, 24),
                    progress=lambda stage, done, total, status: seen.append((done, total)))
    assert seen[0] == (0, 3) and seen[-1] == (3, 3) and len(seen) == 4
