"""A tiny rendered dataset and a tiny network, so training tests take seconds."""

from __future__ import annotations

from pathlib import Path

import pytest

from scanalign.net.config import InvNetConfig, PoseNetConfig
from scanalign.synth.dataset import render_dataset
from scanalign.synth.sampling import PairOptions
from scanalign.train.loop import TrainConfig

TINY_FLOW = InvNetConfig(image_channels=(8, 12, 16), normal_channels=(8, 12, 16),
                         vertex_channels=(8, 12, 16), max_displacement=2,
                         estimator_channels=(16, 16), finest_level=2, upsampler_channels=8)
TINY_POSE = PoseNetConfig(channels=(8, 16), hidden=16)
SIZE = (64, 48)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tiny_dataset")
    options = PairOptions(width=SIZE[0], height=SIZE[1], min_angle=10, max_angle=30,
                          light="mixed")
    render_dataset(root, "train", 4, options, seed=0, workers=1)
    render_dataset(root, "test", 2, options, seed=0, workers=1)
    return root


def tiny_config(data: Path, out: Path, **changes) -> TrainConfig:
    base = dict(data=data, out=out, size=SIZE, batch_size=4, steps=10, lr=1e-3, warmup_steps=2,
                val_every=1000, val_pairs=2, checkpoint_minutes=0.0, log_every=1, workers=0,
                flow=TINY_FLOW, pose=TINY_POSE)
    base.update(changes)
    return TrainConfig(**base)
