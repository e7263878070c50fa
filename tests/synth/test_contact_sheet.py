"""The contact sheet: one row per pair scene, and never written over its input."""

import shutil

import cv2
import pytest

from scanalign.synth.contact_sheet import main
from scanalign.synth.dataset import render_dataset
from scanalign.synth.sampling import PairOptions

OPTIONS = PairOptions(width=48, height=40, min_angle=10, max_angle=30)


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    root = tmp_path_factory.mktemp("sheet")
    render_dataset(root, "test", 2, OPTIONS, seed=0, workers=1)
    return root / "test"


def test_one_row_per_pair(split, tmp_path):
    assert main([str(split), str(tmp_path / "sheet.png"), "--pairs", "2"]) == 0
    sheet = cv2.imread(str(tmp_path / "sheet.png"))
    assert sheet.shape[1] == 6 * OPTIONS.width and sheet.shape[0] > 2 * OPTIONS.height


def test_refuses_to_overwrite_an_input(split, tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(split, copy)
    image = copy / "00000" / "image0.png"
    before = image.read_bytes()
    assert main([str(copy), str(image)]) == 2
    assert "would overwrite an input file" in capsys.readouterr().err
    assert image.read_bytes() == before


@pytest.mark.parametrize("problem", ["missing", "empty"])
def test_bad_input_folder(problem, tmp_path, capsys):
    folder = tmp_path / "split"
    if problem == "empty":
        folder.mkdir()
    assert main([str(folder), str(tmp_path / "sheet.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {folder}") and len(err.splitlines()) == 1
    assert not (tmp_path / "sheet.png").exists()
