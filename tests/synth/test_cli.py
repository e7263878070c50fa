"""`scanalign synth` on the command line: success and exit code 2 for bad input."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from scanalign.cli.main import app
from scanalign.io.pairs import read_pair
from scanalign.synth.objects import library_objects

runner = CliRunner()


def test_renders_a_small_split(tmp_path):
    result = runner.invoke(app, ["synth", str(tmp_path / "ds"), "--split", "test", "--count",
                                 "2", "--size", "48x40", "--workers", "1", "--light",
                                 "inconsistent", "--max-angle", "100"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "ds/test").iterdir()) == ["00000", "00001"]
    assert (tmp_path / "ds/dataset.json").is_file()


def test_extra_objects_are_rendered_and_recorded(tmp_path):
    standard = len(library_objects("train"))
    # Scenes take the objects in turn: scene `standard` gets the first extra one.
    result = runner.invoke(app, ["synth", str(tmp_path / "ds"), "--count", str(standard + 1),
                                 "--size", "32x24", "--workers", "1", "--extra-objects", "1"])
    assert result.exit_code == 0, result.output
    objects = json.loads((tmp_path / "ds/dataset.json").read_text())["splits"]["train"]["objects"]
    assert len(objects) == standard + 9 and "blob-04" in objects
    scene = tmp_path / f"ds/train/{standard:05d}"
    assert json.loads((scene / "scene.json").read_text())["object"] == "blob-04"
    assert read_pair(scene).view0.mask.any()


@pytest.mark.parametrize("args, message", [
    (["--light", "sideways"], "light mode"),
    (["--size", "160by128"], "size"),
    (["--size", "4x4"], "size"),
    (["--count", "0"], "count"),
    (["--shard", "3/2"], "shard"),
    (["--min-angle", "50", "--max-angle", "20"], "angle"),
    (["--split", "val"], "split"),
    (["--dropout", "1.5"], "dropout"),
    (["--sensor-fraction", "-0.1"], "sensor fraction"),
    (["--sequence", "4", "--depth-noise", "0.01", "--sensor-fraction", "0.5"], "--sensor-fraction"),
])
def test_bad_options_exit_2(tmp_path, args, message):
    result = runner.invoke(app, ["synth", str(tmp_path / "ds"), "--count", "1", *args])
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert not (tmp_path / "ds").exists()  # nothing half-written


def test_foreign_folder_and_bad_meshes_exit_2(tmp_path):
    (tmp_path / "other.txt").write_text("x")
    result = runner.invoke(app, ["synth", str(tmp_path), "--count", "1"])
    assert result.exit_code == 2 and "dataset.json" in result.output
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "bad.stl").write_bytes(b"\x00\x01")
    result = runner.invoke(app, ["synth", str(tmp_path / "ds"), "--count", "1", "--meshes",
                                 str(meshes)])
    assert result.exit_code == 2 and "bad.stl" in result.output
