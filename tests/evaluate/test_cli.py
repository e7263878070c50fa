"""`scanalign eval`: a run with every output, and bad input as one line with exit code 2."""

import json
import shutil

from typer.testing import CliRunner

from scanalign.cli.main import app
from scanalign.register.network import DEFAULT_HYPOTHESES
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


def as_recording(sequence_folder, out, with_trajectory=True, units_per_metre=1000):
    """The sequence as an RGB-D recording: z-depth in units_per_metre (mm by default),
    intrinsic JSON, Redwood .log."""
    import cv2
    import numpy as np

    from scanalign.geometry.transforms import invert, make_transform
    from scanalign.io.sequence import read_sequence

    views = read_sequence(sequence_folder).views
    (out / "color").mkdir(parents=True)
    (out / "depth").mkdir()
    lines = []
    for k, view in enumerate(views):
        cv2.imwrite(str(out / "color" / f"{k}.png"), view.image)
        z = np.where(view.mask, np.rint(view.vertices()[..., 2] * units_per_metre), 0)
        cv2.imwrite(str(out / "depth" / f"{k}.png"), z.astype(np.uint16))
        T_world_from_camera = invert(make_transform(view.R, view.t))
        lines += [f"{k} {k} {len(views)}"] + [" ".join(f"{v:.12g}" for v in row)
                                              for row in T_world_from_camera]
    height, width = views[0].shape
    (out / "intrinsic.json").write_text(json.dumps(
        {"width": width, "height": height, "intrinsic_matrix": views[0].K.T.reshape(-1).tolist()}))
    if with_trajectory:
        (out / "trajectory.log").write_text("\n".join(lines) + "\n")
    return out


def test_rgbd_recording_with_its_trajectory(turntable, tmp_path):
    recording = as_recording(turntable, tmp_path / "rec")
    result = run(recording, "--gt", "--json", tmp_path / "r.json")
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "r.json").read_text())["evaluation"]
    assert report["n_views"] == 4 and len(report["aligned_views"]) >= 2
    # Against the .log's camera-to-world poses: a pose read the wrong way round would
    # be tens of degrees off.
    assert report["trajectory"]["rotation_rmse_deg"] < 2.0
    assert report["surface"] is None  # a recording has no object.ply
    without = as_recording(turntable, tmp_path / "bare", with_trajectory=False)
    result = run(without, "--gt")
    assert result.exit_code == 2 and "has no trajectory .log" in result.output, result.output


def test_depth_scale_of_a_recording(turntable, tmp_path):
    # Depth in 1/5000 m (as TUM stores it): read in mm, every camera would sit 5 times
    # too far from the object, and the trajectory's shifts would not match the .log.
    recording = as_recording(turntable, tmp_path / "rec", units_per_metre=5000)
    errors = {}
    for scale in ("5000", "1000"):
        result = run(recording, "--gt", "--depth-scale", scale, "--json", tmp_path / f"{scale}.json")
        assert result.exit_code == 0, result.output
        report = json.loads((tmp_path / f"{scale}.json").read_text())["evaluation"]
        errors[scale] = report["trajectory"]["translation_rmse"]
    assert errors["5000"] < 0.1 * errors["1000"], errors


def test_depth_scale_is_refused_where_it_does_nothing_or_is_not_positive(turntable):
    result = run(turntable, "--gt", "--depth-scale", "5000")
    assert result.exit_code == 2 and "applies to RGB-D recordings" in result.output, result.output
    result = run(turntable, "--gt", "--depth-scale", "0")
    assert result.exit_code == 2 and "--depth-scale 0.0: must be positive" in result.output


def test_a_negative_thread_count_is_refused(turntable):
    result = run(turntable, "--gt", "--threads", "-2")
    assert result.exit_code == 2 and "--threads -2: must be 0" in result.output, result.output


def test_a_damaged_mesh_is_refused_before_the_alignment(turntable, tmp_path, monkeypatch, capfd):
    folder = tmp_path / "seq"
    shutil.copytree(turntable, folder)
    (folder / "object.ply").write_bytes((turntable / "object.ply").read_bytes()[:3000])

    def no_alignment(*args, **kwargs):
        raise AssertionError("aligned before checking the mesh")

    monkeypatch.setattr("scanalign.evaluate.sequences.align_sequence", no_alignment)
    result = run(folder, "--gt")
    assert result.exit_code == 2 and "object.ply: not a readable triangle mesh" in result.output
    assert len(result.output.splitlines()) == 1, result.output
    printed = capfd.readouterr()  # what C++ libraries wrote to the terminal, past CliRunner
    assert printed.out == "" and printed.err == "", printed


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


def test_no_output_is_added_to_a_recording(turntable, tmp_path):
    recording = as_recording(turntable, tmp_path / "rec")
    before = {p: p.read_bytes() for p in recording.rglob("*") if p.is_file()}
    for option, target in (("--plot", recording / "depth" / "recall.png"),
                           ("--plot", recording / "color" / "9.png"),
                           ("--json", recording / "intrinsic.json")):
        result = run(recording, "--gt", option, target)
        expected = "overwrite an input" if target.exists() else "where it would be read as input"
        assert result.exit_code == 2 and expected in result.output, (target, result.output)
    assert {p: p.read_bytes() for p in recording.rglob("*") if p.is_file()} == before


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


def test_a_poses_report_from_align_is_scored_without_aligning_again(turntable, tiny_weights, tmp_path,
                                                                    pair_dataset):
    aligned = runner.invoke(app, ["align", str(turntable), "-o", str(tmp_path / "c.ply"), "--weights",
                                  str(tiny_weights), "--poses", str(tmp_path / "poses.json")])
    assert aligned.exit_code == 0, aligned.output
    result = run(turntable, "--gt", "--poses", tmp_path / "poses.json", "--json", tmp_path / "s.json")
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "s.json").read_text())["evaluation"]
    assert report["estimator"] == f"poses file ({tmp_path / 'poses.json'})"
    assert report["trajectory"]["rotation_rmse_deg"] < 2.0 and report["seconds"] is None
    assert "made from other scans" not in result.output
    # The same report against a copy of the sequence whose view 1 is another scan.
    other = tmp_path / "other"
    shutil.copytree(turntable, other)
    shutil.copy(turntable / "depth2.png", other / "depth1.png")
    result = run(other, "--gt", "--poses", tmp_path / "poses.json")
    assert result.exit_code == 0, result.output
    assert (f"poses.json: made from other scans (the depth of {other / 'depth1.png'} differs"
            in " ".join(result.output.split()))
    for args, message in (((turntable, "--gt", "--poses", tmp_path / "poses.json", "--weights", tiny_weights),
                           "--weights, --methods and --limit do not apply"),
                          ((pair_dataset, "--gt", "--poses", tmp_path / "poses.json"),
                           "--poses scores a sequence's poses report"),
                          ((turntable, "--gt", "--poses", tmp_path / "none.json"),
                           "none.json: file is missing")):
        result = run(*args)
        assert result.exit_code == 2 and message in result.output, result.output


def test_a_sequence_is_aligned_with_the_options_given_as_for_align(turntable, tiny_weights, tmp_path,
                                                                  monkeypatch):
    import scanalign.evaluate.sequences as sequences

    asked = []

    class Recording(sequences.NetworkHypotheses):  # the real hypotheses, their methods noted
        def __init__(self, estimator, methods):
            asked.append(methods)
            super().__init__(estimator, methods)

    monkeypatch.setattr(sequences, "NetworkHypotheses", Recording)

    def evaluated(*options):
        out = tmp_path / f"{len(list(tmp_path.iterdir()))}.json"
        result = run(turntable, "--gt", "--weights", tiny_weights, "--json", out, *options)
        assert result.exit_code == 0, result.output
        return json.loads(out.read_text())["evaluation"]

    classical = evaluated("--pose", "none", "--no-turntable", "--no-joint")
    assert classical["estimator"] == "classical: FPFH + RANSAC, ICP, pose graph"
    assert not any(p["method"].startswith("net") for p in classical["pairs"])
    no_loop = evaluated("--no-loop")
    assert not no_loop["loop_closed"] and all(p["kind"] == "odometry" for p in no_loop["pairs"])
    assert evaluated()["estimator"].startswith("network")
    skipping = evaluated("--pose", "3step", "--skip-edges")
    assert any(p["kind"] == "skip" for p in skipping["pairs"])
    assert asked[-2:] == [DEFAULT_HYPOTHESES, ("3step",)]


def test_align_options_are_refused_where_they_do_not_apply(pair_dataset, turntable, tmp_path):
    result = run(pair_dataset, "--gt", "--no-loop")
    assert result.exit_code == 2 and "apply to sequences, and this is pairs" in result.output, result.output
    (tmp_path / "poses.json").write_text("{}")
    result = run(turntable, "--gt", "--poses", tmp_path / "poses.json", "--pose", "none")
    assert result.exit_code == 2 and "a poses report is scored as it is" in result.output, result.output


def test_the_room_around_a_scan_is_cut_away_as_for_align(pair_dataset, tmp_path):
    from scanalign.io.views import write_view
    from tests.register.scenes import cached_turntable, in_a_room

    room = tmp_path / "room"
    room.mkdir()
    for k, view in enumerate(cached_turntable(8, 45.0)):
        write_view(room, k, in_a_room(view))
    ate = {}
    for name, extra in (("as seen", ()), ("isolated", ("--depth-range", ":5", "--remove-plane"))):
        result = run(room, "--gt", "--pose", "none", "--json", tmp_path / f"{name}.json", *extra)
        assert result.exit_code == 0, result.output
        report = json.loads((tmp_path / f"{name}.json").read_text())["evaluation"]
        ate[name] = report["trajectory"]["rotation_rmse_deg"]
    assert ate["isolated"] < 0.5 * ate["as seen"], ate
    result = run(pair_dataset, "--gt", "--depth-range", ":5")
    assert result.exit_code == 2 and "apply to sequences and recordings" in result.output, result.output
    # A poses report is scored on the views as its alignment kept them.
    report = tmp_path / "poses.json"
    aligned = runner.invoke(app, ["align", str(room), "-o", str(tmp_path / "c.ply"), "--pose", "none",
                                  "--poses", str(report), "--depth-range", ":5", "--remove-plane"])
    assert aligned.exit_code == 0, aligned.output
    result = run(room, "--gt", "--poses", report, "--json", tmp_path / "scored.json")
    assert result.exit_code == 0, result.output
    scored = json.loads((tmp_path / "scored.json").read_text())["evaluation"]
    isolated = json.loads((tmp_path / "isolated.json").read_text())["evaluation"]
    assert scored["object_size"] == isolated["object_size"]
    result = run(room, "--gt", "--poses", report, "--depth-range", ":4")
    assert result.exit_code == 2 and "aligned with --depth-range :5 and --remove-plane" in result.output


def test_a_sequence_of_one_view_is_named(turntable, tmp_path):
    one = tmp_path / "one"
    one.mkdir()
    for name in ("image0.png", "depth0.png", "normal0.png", "data0.json", "object.ply"):
        shutil.copy(turntable / name, one / name)
    result = run(one, "--gt")
    assert result.exit_code == 2, result.output
    assert f"{one}: holds 1 view(s); at least 2 are needed" in " ".join(result.output.split())


def test_a_full_disk_while_writing_the_plot_leaves_no_report(turntable, tmp_path, monkeypatch):
    import errno

    import scanalign.evaluate.run as run_module
    from scanalign.io.atomic import atomic_path

    def full(panels, path, thresholds):
        with atomic_path(path):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(run_module, "plot_recall", full)
    result = run(turntable, "--gt", "--pose", "none", "--json", tmp_path / "e.json",
                 "--markdown", tmp_path / "e.md", "--plot", tmp_path / "e.png")
    assert result.exit_code == 2, result.output
    printed = " ".join(result.output.split())
    assert f"{tmp_path / 'e.png'}: could not be written: No space left on device" in printed
    assert "Traceback" not in result.output and list(tmp_path.iterdir()) == []


def test_methods_that_name_no_method_are_refused(pair_dataset):
    result = run(pair_dataset, "--gt", "--methods", " , ")
    assert result.exit_code == 2 and "names no method" in result.output, result.output
