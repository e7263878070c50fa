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
    (["--depth-noise", "nan"], "--depth-noise"),
    (["--sequence", "3", "--depth-noise", "nan"], "--depth-noise"),
    (["--step", "45"], "--step is for --sequence"),
    (["--object", "rock-03"], "--object is for --sequence"),
    (["--turntable", "2"], "turntable axis probability 2.0"),
    (["--turntable", "nan"], "turntable axis probability nan"),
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


def test_a_refused_render_leaves_the_manifest_as_it_was(tmp_path):
    args = ["synth", str(tmp_path / "ds"), "--count", "1", "--size", "32x24", "--workers", "1"]
    assert runner.invoke(app, args).exit_code == 0
    manifest = (tmp_path / "ds/dataset.json").read_bytes()
    result = runner.invoke(app, [*args[:2], "--count", "5", *args[4:]])  # without --resume
    assert result.exit_code == 2 and "pass --resume" in result.output, result.output
    assert (tmp_path / "ds/dataset.json").read_bytes() == manifest


@pytest.mark.parametrize("kind", [["--count", "1"], ["--sequence", "2"]])
def test_an_output_under_a_file_is_one_line_naming_it(tmp_path, kind):
    (tmp_path / "afile").write_text("notes")
    out = tmp_path / "afile" / "ds"
    result = runner.invoke(app, ["synth", str(out), "--size", "32x24", *kind])
    assert result.exit_code == 2, result.output
    assert "could not be created" in result.output and str(tmp_path / "afile") in result.output
    assert len(result.output.strip().splitlines()) == 1 and (tmp_path / "afile").read_text() == "notes"


@pytest.mark.parametrize("args", [["--min-angle", "5"], ["--resume"], ["--count", "3"],
                                  ["--count", "1000"], ["--workers", "2"]])  # defaults too
def test_a_sequence_refuses_the_options_of_pair_datasets(tmp_path, args):
    result = runner.invoke(app, ["synth", str(tmp_path / "s"), "--sequence", "3", *args])
    assert result.exit_code == 2, result.output
    assert f"{args[0]} is for pair datasets, not --sequence" in result.output
    assert not (tmp_path / "s").exists()
