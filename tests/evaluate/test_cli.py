"""`scanalign eval`: a run with every output, and bad input as one line with exit code 2."""

import json
import shutil

from typer.testing import CliRunner

from scanalign.cli.main import app
from tests.evaluate.conftest import copy_without_pose

runner = CliRunner()


def run(*args):
    return runner.invoke(app, ["eval", *map(str, args)])


def test_pairs_with_every_output(pair_dataset, tiny_weights, tmp_path):
    out = tmp_path / "r"
    result = run(pair_dataset, "--gt", "--methods", "net-3step,icp", "--weights", tiny_weights,
                 "--limit", "2", "--json", f"{out}.json", "--markdown", f"{out}.md",
                 "--plot", f"{out}.png")
    assert result.exit_code == 0, result.output
    assert "Poses, all pairs (2 pairs)" in result.output and "net-3step" in result.output
    document = json.loads((tmp_path / "r.json").read_text())
    assert document["evaluation"]["methods"] == ["net-3step", "icp"] and document["seed"] == 0
    assert (tmp_path / "r.md").is_file() and (tmp_path / "r.png").is_file()


def test_sequence(turntable, tiny_weights):
    result = run(turntable, "--gt", "--weights", tiny_weights)
    assert result.exit_code == 0, result.output
    assert "ATE rotation RMSE" in result.output and "Chamfer" in result.output


def test_without_gt_flag(pair_dataset):
    result = run(pair_dataset)
    assert result.exit_code == 2 and "pass --gt" in result.output


def test_dataset_without_ground_truth_names_the_file(pair_dataset, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(pair_dataset, root)
    scene = root / "test" / "00000"
    shutil.rmtree(scene)
    copy_without_pose(pair_dataset / "test" / "00000", scene, 0)
    result = run(root, "--gt", "--methods", "icp")
    assert result.exit_code == 2, result.output
    assert "00000/data0.json: has no ground-truth pose ('R' and 't')" in result.output
    assert "Traceback" not in result.output


def test_sequence_without_ground_truth_names_the_file(turntable, tmp_path):
    folder = copy_without_pose(turntable, tmp_path / "seq", 3)
    result = run(folder, "--gt")
    assert result.exit_code == 2 and "data3.json: has no ground-truth pose" in result.output


def test_output_folder_missing(pair_dataset, tmp_path):
    result = run(pair_dataset, "--gt", "--json", tmp_path / "no" / "r.json")
    assert result.exit_code == 2 and "does not exist" in result.output


def test_missing_path(tmp_path):
    result = run(tmp_path / "nothing", "--gt")
    assert result.exit_code == 2 and "does not exist" in result.output


def test_outputs_never_overwrite_the_input(turntable):
    before = {p: p.read_bytes() for p in turntable.iterdir()}
    for option, name in (("--json", "data1.json"), ("--markdown", "notes.md"), ("--plot", "image0.png")):
        target = turntable / name
        if not target.exists():
            target.write_bytes(b"mine")
            before[target] = b"mine"
        result = run(turntable, "--gt", option, target)
        assert result.exit_code == 2 and "overwrite an input" in result.output, result.output
    assert {p: p.read_bytes() for p in turntable.iterdir()} == before
    (turntable / "notes.md").unlink()


def test_an_output_named_like_an_input_file_is_refused(turntable):
    result = run(turntable, "--gt", "--json", turntable / "data9.json")
    assert result.exit_code == 2 and "read as input" in result.output, result.output
    assert not (turntable / "data9.json").exists()


def test_output_suffixes(pair_dataset, tmp_path):
    for option, name, suffix in (("--plot", "r.jpg", ".png"), ("--markdown", "r.ply", ".md"),
                                 ("--json", "r.txt", ".json")):
        result = run(pair_dataset, "--gt", option, tmp_path / name)
        assert result.exit_code == 2 and f"must end in {suffix}" in result.output, result.output
        assert not (tmp_path / name).exists()


def test_limit_is_refused_for_a_sequence(turntable):
    result = run(turntable, "--gt", "--limit", "2")
    assert result.exit_code == 2 and "--limit applies to pair datasets" in result.output
    # Refused inside the progress display, which never showed: one line, no blank one.
    assert len(result.output.splitlines()) == 1, result.output
