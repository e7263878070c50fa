"""evaluate_pairs on a tiny rendered dataset: every method on every pair, failures counted,
light modes read, bad input refused with the file named."""

import dataclasses
import json
import math
import shutil

import numpy as np
import pytest

from scanalign.errors import InputError
from scanalign.evaluate.methods import METHOD_NAMES, Method
from scanalign.evaluate.pairs import evaluate_pair, evaluate_pairs
from scanalign.evaluate.summary import summarise
from scanalign.io.dataset import scene_info
from scanalign.io.pairs import read_pair
from tests.evaluate.conftest import copy_without_pose


def lights(root):
    return [json.loads((s / "scene.json").read_text())["light_mode"]
            for s in sorted((root / "test").iterdir())]


class TestEvaluatePairs:
    def test_every_method_on_every_pair(self, pair_evaluation):
        ev = pair_evaluation
        assert ev.methods == METHOD_NAMES and len(ev.records) == 3
        for record in ev.records:
            assert [o.method for o in record.outcomes] == list(METHOD_NAMES)
            assert all(o.seconds > 0 for o in record.outcomes)
            assert 20 <= record.angle_deg <= 40 and record.step_bin in (15, 30, 45)

    def test_flow_errors_of_visible_and_occluded_points(self, pair_evaluation):
        for record in pair_evaluation.records:
            assert record.flow.epe_visible > 0 and 0 <= record.flow.fl_visible <= 100
            assert record.flow.epe_occluded is None or record.flow.epe_occluded > 0
        assert "full resolution" in pair_evaluation.flow_resolution

    def test_icp_refinement_finds_the_small_steps(self, pair_evaluation):
        # a 20-40 degree step from FPFH + RANSAC + ICP on clean renders
        summary = pair_evaluation.group().method("fpfh-ransac+icp")
        assert summary.recall_15 > 50 and summary.failures == 0

    def test_light_modes_come_from_scene_json(self, pair_evaluation, pair_dataset):
        assert [r.light for r in pair_evaluation.records] == lights(pair_dataset)
        for light in set(lights(pair_dataset)):
            assert pair_evaluation.group(light).pairs == lights(pair_dataset).count(light)

    def test_same_seed_same_figures(self, pair_evaluation, pair_dataset, tiny_weights):
        again = evaluate_pairs(pair_dataset, methods=["fpfh-ransac+icp", "net-3step"],
                               weights=tiny_weights, limit=1, seed=0)
        first = {o.method: o.errors for o in pair_evaluation.records[0].outcomes}
        for o in again.records[0].outcomes:   # up to Open3D's threaded reductions
            assert dataclasses.astuple(o.errors) == pytest.approx(
                dataclasses.astuple(first[o.method]), rel=1e-9)


def test_a_failing_method_is_counted(pair_dataset):
    folder = sorted((pair_dataset / "test").iterdir())[0]

    def broken(ctx):
        raise RuntimeError("no pose")

    methods = [Method("broken", broken), Method("identity", lambda ctx: np.eye(4))]
    record = evaluate_pair(read_pair(folder), methods, None, 0, folder)
    failed = record.outcomes[0]
    assert failed.failed and "no pose" in failed.error and math.isinf(failed.errors.ae_cube)
    summary = summarise([record], ["broken", "identity"])[0]
    broken_summary = summary.method("broken")
    assert broken_summary.failures == 1 and broken_summary.recall_15 == 0.0
    assert broken_summary.rre_median_deg is None and broken_summary.ae_cube_mean is None
    identity = summary.method("identity")
    assert identity.failures == 0 and identity.rre_median_deg == pytest.approx(record.angle_deg)


class TestBadInput:
    def test_missing_ground_truth_names_the_file(self, pair_dataset, tmp_path):
        root = tmp_path / "ds"
        shutil.copytree(pair_dataset, root)
        scene = sorted((root / "test").iterdir())[1]
        shutil.rmtree(scene)
        copy_without_pose(pair_dataset / "test" / scene.name, scene, 1)
        with pytest.raises(InputError, match=rf"{scene.name}/data1.json: has no ground-truth pose"):
            evaluate_pairs(root, methods=["icp"])

    def test_missing_split(self, pair_dataset):
        with pytest.raises(InputError, match="train: holds no pair scenes"):
            evaluate_pairs(pair_dataset, split="train")

    def test_a_split_that_no_dataset_has_is_named(self, pair_dataset):
        with pytest.raises(InputError, match="--split foo: a dataset's splits are train and test"):
            evaluate_pairs(pair_dataset, split="foo")

    def test_unknown_method(self, pair_dataset):
        with pytest.raises(InputError, match="unknown method.*nope"):
            evaluate_pairs(pair_dataset, methods=["nope"])

    def test_refinement_weights_are_needed_only_by_the_methods_that_refine(self, pair_dataset,
                                                                          tiny_weights, tmp_path,
                                                                          monkeypatch):
        monkeypatch.setenv("SCANALIGN_REFINE_WEIGHTS", str(tmp_path / "none.safetensors"))
        ev = evaluate_pairs(pair_dataset, methods=["net-3step"], weights=tiny_weights, limit=1)
        assert list(ev.methods) == ["net-3step"]
        for refining in ("net-refined+icp", "scanalign"):
            with pytest.raises(InputError, match=r"SCANALIGN_REFINE_WEIGHTS\): no such weights file, which"):
                evaluate_pairs(pair_dataset, methods=[refining], weights=tiny_weights, limit=1)

    def test_named_network_method_without_weights(self, pair_dataset, tmp_path):
        with pytest.raises(InputError, match="no such weights file, which net-3step need"):
            evaluate_pairs(pair_dataset, methods=["net-3step"], weights=tmp_path / "none.safetensors")

    def test_default_methods_without_the_shipped_weights_leave_the_network_out(self, pair_dataset,
                                                                               tmp_path, monkeypatch):
        from scanalign.register import network

        monkeypatch.delenv(network.WEIGHTS_ENV, raising=False)
        monkeypatch.setattr(network, "SHIPPED_WEIGHTS", tmp_path / "none.safetensors")
        ev = evaluate_pairs(pair_dataset, limit=1)
        assert not any(m.startswith("net") for m in ev.methods)
        assert "left out net-1step" in ev.warnings[0] and ev.records[0].flow is None

    def test_weights_named_by_the_environment_but_missing_are_an_error(self, pair_dataset, tmp_path,
                                                                        monkeypatch):
        monkeypatch.setenv("SCANALIGN_WEIGHTS", str(tmp_path / "none.safetensors"))
        with pytest.raises(InputError, match=r"none.safetensors \(from \$SCANALIGN_WEIGHTS\): no such"):
            evaluate_pairs(pair_dataset, limit=1)


def test_light_falls_back_to_the_manifest(pair_dataset, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(pair_dataset, root)
    manifest = json.loads((root / "dataset.json").read_text())
    manifest["splits"]["test"]["light"] = "inconsistent"
    (root / "dataset.json").write_text(json.dumps(manifest))
    scene = sorted((root / "test").iterdir())[0]
    (scene / "scene.json").unlink()
    assert scene_info(scene) == {"object": "unknown", "light": "inconsistent"}
