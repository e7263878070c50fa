"""Tiny rendered pairs and a sequence, and an untrained tiny network, built once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from scanalign.net.config import InvNetConfig, PoseNetConfig
from scanalign.net.flow2pose import Flow2PoseNet
from scanalign.net.weights import save_weights
from scanalign.synth import PairOptions, render_dataset, render_sequence

SIZE = (80, 64)
TINY_FLOW = InvNetConfig(image_channels=(8, 12, 16), normal_channels=(8, 12, 16),
                         vertex_channels=(8, 12, 16), max_displacement=2,
                         estimator_channels=(16, 16), finest_level=2, upsampler_channels=8)
TINY_POSE = PoseNetConfig(channels=(8, 16), hidden=16)


@pytest.fixture(scope="session")
def pair_dataset(tmp_path_factory) -> Path:
    """Three test pairs of both light modes, 20-40 degrees apart."""
    root = tmp_path_factory.mktemp("pairs")
    options = PairOptions(width=SIZE[0], height=SIZE[1], min_angle=20, max_angle=40, light="mixed")
    render_dataset(root, "test", 3, options, seed=0, workers=1)
    return root


@pytest.fixture(scope="session")
def turntable(tmp_path_factory) -> Path:
    """A 4-view, 90-degree turntable with ground truth and object.ply."""
    return render_sequence(tmp_path_factory.mktemp("seq") / "turntable", 4, 90.0, 0,
                           "inconsistent", SIZE, seed=0)


@pytest.fixture(scope="session")
def tiny_weights(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("weights") / "tiny.safetensors"
    save_weights(Flow2PoseNet(TINY_FLOW, TINY_POSE), path, {"size": "64x48"})
    return path


@pytest.fixture(scope="session")
def pair_evaluation(pair_dataset, tiny_weights):
    """Every method on the tiny dataset, with the tiny network."""
    from scanalign.evaluate.pairs import evaluate_pairs

    return evaluate_pairs(pair_dataset, weights=tiny_weights, seed=0)


@pytest.fixture(scope="session")
def sequence_evaluation(turntable, tiny_weights):
    from scanalign.evaluate.sequences import evaluate_sequence

    return evaluate_sequence(turntable, weights=tiny_weights)


def copy_without_pose(source: Path, target: Path, view: int) -> Path:
    """A copy of a scene or sequence folder whose data<view>.json lacks R and t."""
    import json
    import shutil

    shutil.copytree(source, target)
    path = target / f"data{view}.json"
    meta = json.loads(path.read_text())
    del meta["R"], meta["t"]
    path.write_text(json.dumps(meta))
    return target
