"""Paths in reports: relative inside the working directory, untouched outside it."""

from pathlib import Path

from scanalign.io.paths import readable


def test_path_inside_the_working_directory_becomes_relative(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert readable(tmp_path / "weights" / "w.safetensors") == Path("weights/w.safetensors")


def test_path_outside_the_working_directory_stays_as_given(tmp_path, monkeypatch):
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    outside = tmp_path / "other" / "w.safetensors"
    assert readable(outside) == outside
