"""`scanalign info` and the bad inputs every loader refuses (exit 2, one line, no traceback)."""

import dataclasses
import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from scanalign.cli.main import app
from scanalign.io.views import write_view
from tests.conftest import sphere_view

runner = CliRunner()


def _sequence(folder, n=3):
    folder.mkdir(exist_ok=True)
    for k in range(n):
        write_view(folder, k, sphere_view(seed=k))
    return folder


def _info(path):
    return runner.invoke(app, ["info", str(path)])


def test_info_summarises_a_sequence(tmp_path):
    result = _info(_sequence(tmp_path / "seq"))
    assert result.exit_code == 0, result.output
    assert "sequence" in result.output and "views: 3" in result.output
    assert "64x48" in result.output and "ground-truth poses: yes" in result.output


def test_info_warns_of_what_align_would_refuse(tmp_path):
    folder = _sequence(tmp_path / "one", n=1)
    view = sphere_view(seed=1)
    depth = np.zeros_like(view.depth)
    depth[10, 10:15] = view.depth[view.mask][:5]
    write_view(folder, 1, dataclasses.replace(view, depth=depth))
    result = _info(folder)
    assert result.exit_code == 0, result.output
    assert "depth1.png: only 5 valid depth pixels, align needs at least 500" in result.output
    assert "warning: " + str(folder / "depth0.png") not in result.output
    result = _info(_sequence(tmp_path / "single", n=1))
    assert "holds 1 view(s), align needs at least 2" in result.output


def test_info_of_a_dataset_names_the_scene_it_shows(tmp_path):
    from scanalign.synth.dataset import render_dataset
    from scanalign.synth.sampling import PairOptions

    render_dataset(tmp_path, "test", 2, PairOptions(width=48, height=40), seed=0, workers=1)
    result = runner.invoke(app, ["info", str(tmp_path)], env={"COLUMNS": "300"})
    assert result.exit_code == 0, result.output
    assert "test: 2 pair scenes (light consistent, 48x40, 10-60 deg apart, seed 0)" in result.output
    assert "generator: scanalign.synth version" in result.output and "warning" not in result.output
    assert f"the views below are the first scene's, {tmp_path / 'test' / '00000'}" in result.output


def test_info_warns_of_a_dataset_rendered_in_part_or_empty(tmp_path):
    from scanalign.synth.dataset import render_dataset
    from scanalign.synth.sampling import PairOptions

    render_dataset(tmp_path / "ds", "train", 3, PairOptions(width=48, height=40), seed=0, workers=1)
    manifest = json.loads((tmp_path / "ds/dataset.json").read_text())
    manifest["splits"]["train"]["count"] = 400  # as an interrupted synth of 400 leaves it
    (tmp_path / "ds/dataset.json").write_text(json.dumps(manifest))
    result = runner.invoke(app, ["info", str(tmp_path / "ds")], env={"COLUMNS": "300"})
    assert result.exit_code == 0, result.output
    assert "train: 3 of 400 pair scenes" in result.output
    assert "3 of the 400 scenes its manifest records are rendered" in result.output
    assert "valid depth pixels" not in result.output  # pair scenes are not aligned
    (tmp_path / "empty" / "train").mkdir(parents=True)
    result = runner.invoke(app, ["info", str(tmp_path / "empty")], env={"COLUMNS": "300"})
    assert result.exit_code == 0, result.output
    assert "holds no pair scenes" in result.output and "dataset.json: missing" in result.output


def test_info_warns_of_a_damaged_mesh(tmp_path):
    folder = _sequence(tmp_path / "seq")
    (folder / "object.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 9\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 3\n"
        b"property list uchar int vertex_indices\nend_header\n" + bytes(20))
    result = runner.invoke(app, ["info", str(folder)], env={"COLUMNS": "300"})
    assert result.exit_code == 0, result.output
    assert "mesh: no" in result.output
    assert "object.ply: not a readable triangle mesh" in result.output
    assert "eval --gt would refuse it" in result.output


@pytest.mark.parametrize("module", ["scanalign", "scanalign.cli"])
def test_runs_as_a_module(module):
    import subprocess
    import sys

    from scanalign import __version__

    done = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == f"scanalign {__version__}", done


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.startswith("scanalign ")


def _edit_json(path, **changes):
    meta = json.loads(path.read_text())
    meta.update(changes)
    path.write_text(json.dumps(meta))


def _drop_key(path, key):
    meta = json.loads(path.read_text())
    del meta[key]
    path.write_text(json.dumps(meta))


def _bad_cases():
    return {
        "missing data json": (lambda f: (f / "data1.json").unlink(), "data1.json: file is missing"),
        "view without depth": (lambda f: (f / "depth1.png").unlink(), "depth1.png: file is missing"),
        "8-bit depth": (lambda f: cv2.imwrite(str(f / "depth1.png"), np.ones((48, 64), np.uint8)),
                        "depth1.png: expected a 16-bit PNG"),
        "3-channel depth": (lambda f: cv2.imwrite(str(f / "depth1.png"),
                                                  np.ones((48, 64, 3), np.uint16)),
                            "depth1.png: expected 1 channel"),
        "gray normals": (lambda f: cv2.imwrite(str(f / "normal1.png"), np.ones((48, 64), np.uint8)),
                         "normal1.png: expected 3 channel"),
        "image of other size": (lambda f: cv2.imwrite(str(f / "image1.png"),
                                                      np.ones((20, 30), np.uint8)),
                                "image1.png: size 30x20 differs"),
        "json does not parse": (lambda f: (f / "data1.json").write_text("{not json"),
                                "data1.json: not valid JSON"),
        "json lacks K": (lambda f: _drop_key(f / "data1.json", "K"), "data1.json: missing key 'K'"),
        "json lacks minDepth": (lambda f: _drop_key(f / "data1.json", "minDepth"),
                                "missing key 'minDepth'"),
        "json lacks maxDepth": (lambda f: _drop_key(f / "data1.json", "maxDepth"),
                                "missing key 'maxDepth'"),
        "singular K": (lambda f: _edit_json(f / "data1.json", K=[[1, 0, 0], [0, 0, 0], [0, 0, 1]]),
                       "data1.json: K is singular"),
        "min >= max depth": (lambda f: _edit_json(f / "data1.json", minDepth=5.0, maxDepth=5.0),
                             "minDepth (5.0) must be below maxDepth"),
        "all-zero depth": (lambda f: cv2.imwrite(str(f / "depth1.png"), np.zeros((48, 64), np.uint16)),
                           "depth1.png: depth has no valid pixel"),
        "NaN in json": (lambda f: (f / "data1.json").write_text(
            (f / "data1.json").read_text().replace('"minDepth": ', '"minDepth": NaN, "x": ')),
            "'minDepth' must be a finite number"),
        "infinite K": (lambda f: _edit_json(f / "data1.json", K=[[1e400, 0, 0], [0, 1, 0], [0, 0, 1]]),
                       "'K' holds NaN or infinite values"),
        "views of different sizes": (lambda f: write_view(f, 2, sphere_view(width=32, height=24)),
                                     "depth2.png: size 32x24 differs from view 0's 64x48"),
        "not a png": (lambda f: (f / "image1.png").write_bytes(b"junk"),
                      "image1.png: not a readable PNG"),
        "negative minDepth": (lambda f: _edit_json(f / "data1.json", minDepth=-0.5),
                              "data1.json: minDepth (-0.5) must not be negative"),
        "K not an intrinsic": (lambda f: _edit_json(f / "data1.json",
                                                    K=[[60, 0, 32], [0, 60, 24], [0.01, 0, 2]]),
                               "data1.json: K is not an intrinsic matrix (its last row must be 0 0 1"),
        "negative focal length": (lambda f: _edit_json(f / "data1.json",
                                                       K=[[-60, 0, 32], [0, 60, 24], [0, 0, 1]]),
                                  "K's focal lengths must be positive"),
        "integer beyond a float": (lambda f: (f / "data1.json").write_text(
            (f / "data1.json").read_text().replace('"minDepth": ', '"minDepth": 1' + "0" * 400 + ', "x": ')),
            "'minDepth' must be a finite number"),
        "integer beyond a float in K": (lambda f: (f / "data1.json").write_text(
            json.dumps({**json.loads((f / "data1.json").read_text()), "K": "@"}).replace(
                '"@"', "[[1" + "0" * 400 + ", 0, 0], [0, 1, 0], [0, 0, 1]]")),
            "'K' must be numbers of shape (3, 3)"),
        "zero-padded number": (lambda f: (f / "image1.png").rename(f / "image01.png"),
                               "image01.png: view numbers carry no leading zeros (image1.png)"),
        "binary json": (lambda f: (f / "data1.json").write_bytes(bytes(range(128, 256))),
                        "data1.json: not a text file"),
    }


@pytest.mark.parametrize("case", sorted(_bad_cases()))
def test_bad_input_gives_one_line_and_exit_2(tmp_path, case):
    damage, message = _bad_cases()[case]
    folder = _sequence(tmp_path / "seq")
    damage(folder)
    result = _info(folder)
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert "Traceback" not in result.output
    assert str(folder) in result.output


def test_folder_with_no_views(tmp_path):
    result = _info(tmp_path)
    assert result.exit_code == 2 and "holds no views" in result.output


def test_missing_path():
    result = _info("/no/such/folder")
    assert result.exit_code == 2 and "does not exist" in result.output


def test_info_says_which_views_have_their_normals_computed(tmp_path):
    folder = _sequence(tmp_path / "seq")
    (folder / "normal1.png").unlink()
    result = runner.invoke(app, ["info", str(folder)], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    rows = {line.split("│")[1].strip(): line for line in result.output.splitlines() if line.count("│") > 3}
    assert "from depth" in rows["1"] and "from depth" not in rows["0"] + rows["2"]
    assert "no normal<k>.png for view(s) 1: their normals are computed from the depth" in result.output


def test_info_reads_a_recording_in_other_depth_units(tmp_path):
    from tests.evaluate.test_cli import as_recording

    recording = as_recording(_sequence(tmp_path / "seq"), tmp_path / "rec", units_per_metre=5000)
    depth_max = {}
    for scale in ("1000", "5000"):
        result = runner.invoke(app, ["info", str(recording), "--depth-scale", scale], env={"COLUMNS": "200"})
        assert result.exit_code == 0, result.output
        depth_max[scale] = float(result.output.split("depth ")[1].split(" .. ")[1].split()[0])
    assert depth_max["1000"] == pytest.approx(5 * depth_max["5000"], rel=0.01)
    result = runner.invoke(app, ["info", str(tmp_path / "seq"), "--depth-scale", "1000"])
    assert result.exit_code == 2 and "applies to RGB-D recordings" in result.output


def test_info_counts_what_a_depth_range_and_the_plane_cut_keep(tmp_path):
    from tests.register.scenes import cached_turntable, in_a_room

    folder = tmp_path / "room"
    folder.mkdir()
    views = cached_turntable(2, 45.0)
    for k, view in enumerate(views):
        write_view(folder, k, in_a_room(view))
    everything = runner.invoke(app, ["info", str(folder)])
    kept = runner.invoke(app, ["info", str(folder), "--depth-range", ":5", "--remove-plane"])
    assert everything.exit_code == 0 and kept.exit_code == 0, kept.output
    height, width = views[0].shape
    assert f"│ {width * height} (100 %)" in everything.output
    # Of the room, the blob alone is left (within a few pixels of its rendered mask).
    counts = [int(line.split("│")[3].split()[0]) for line in kept.output.splitlines()
              if line.startswith("│ ") and "x" in line.split("│")[2]]
    assert len(counts) == 2
    for count, view in zip(counts, views, strict=True):
        assert abs(count - int(view.mask.sum())) <= 0.02 * view.mask.sum()


def test_a_corrupt_png_says_so_in_one_line_with_nothing_from_libpng(tmp_path, capfd):
    folder = _sequence(tmp_path / "seq")
    data = bytearray((folder / "depth1.png").read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside the image data: its CRC no longer matches
    (folder / "depth1.png").write_bytes(bytes(data))
    result = _info(folder)
    assert result.exit_code == 2 and "depth1.png: not a readable PNG" in result.output
    assert "libpng" not in capfd.readouterr().err


def test_info_describes_a_weights_file_and_names_a_damaged_one(tmp_path):
    from scanalign.net.flow2pose import Flow2PoseNet
    from scanalign.net.weights import save_weights
    from tests.train.conftest import TINY_FLOW, TINY_POSE

    weights = tmp_path / "w.safetensors"
    save_weights(Flow2PoseNet(TINY_FLOW, TINY_POSE), weights, {"step": "7", "size": "64x48"})
    result = runner.invoke(app, ["info", str(weights)], env={"COLUMNS": "300"})
    assert result.exit_code == 0, result.output
    assert "Flow2PoseNet weights" in result.output
    assert "network resolution: 64x48, training step: 7" in result.output and "sha256: " in result.output
    weights.write_bytes(weights.read_bytes()[:100])
    result = _info(weights)
    assert result.exit_code == 2 and "w.safetensors: not a readable safetensors" in result.output
    (tmp_path / "notes.txt").write_text("x")
    result = _info(tmp_path / "notes.txt")
    assert result.exit_code == 2 and "notes.txt: is a file; info reads" in result.output
