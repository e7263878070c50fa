"""NetworkEstimate: the refined pose is computed only when ICP starts from it, and only
after FPFH + RANSAC; batched passes equal single ones; prepared pairs run no second pass;
the refined pose's passes run on the refinement weights."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from scanalign.errors import InputError
from scanalign.net.flips import ALL_FLIPS, NO_FLIPS
from scanalign.net.flow2pose import Flow2PoseNet
from scanalign.net.weights import save_weights, weights_sha256
from scanalign.pipeline import AlignOptions, align_sequence
from scanalign.register import network
from scanalign.register.network import (
    REFINED,
    NetworkEstimate,
    NetworkHypotheses,
    NetworkPoseEstimator,
)
from scanalign.reproject import refine_by_reprojection
from tests.evaluate.conftest import TINY_FLOW, TINY_POSE
from tests.register.scenes import cached_turntable


def _estimate(calls: list) -> NetworkEstimate:
    poses = {name: np.eye(4) * (k + 1) for k, name in enumerate(("1step", "3step", "procrustes"))}

    def refine(T):
        calls.append(T)
        return T + 1
    return NetworkEstimate(poses, np.zeros((4, 4, 2)), np.ones((4, 4), bool), refine)


def test_the_refined_pose_starts_from_procrustes_and_only_when_asked():
    calls = []
    estimate = _estimate(calls)
    procrustes, refined = estimate.hypotheses(("procrustes", REFINED))
    assert procrustes.name == "net-procrustes" and not procrustes.last_resort
    assert refined.name == f"net-{REFINED}" and refined.last_resort and calls == []
    assert np.array_equal(refined.start_pose(), estimate.poses["procrustes"] + 1)
    assert len(calls) == 1 and np.array_equal(calls[0], estimate.poses["procrustes"])


def test_the_refined_pose_alone_is_no_last_resort():
    (refined,) = _estimate([]).hypotheses((REFINED,))
    assert not refined.last_resort  # `align --pose refined` starts ICP from it first


@pytest.fixture(scope="module")
def tiny_estimator(tmp_path_factory) -> NetworkPoseEstimator:
    """An untrained tiny network: batching must not change what it computes."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / "tiny.safetensors"
    save_weights(Flow2PoseNet(TINY_FLOW, TINY_POSE), path, {"size": "64x48"})
    return NetworkPoseEstimator(path)


def _pairs(n_views: int = 4):
    views = cached_turntable(n_views, 45)
    return [(views[k], views[k + 1]) for k in range(n_views - 1)]


def test_a_batched_pass_equals_one_pair_at_a_time(tiny_estimator, monkeypatch):
    monkeypatch.setattr(network, "PAIRS_PER_PASS", 2)
    pairs, passes = _pairs(), []
    batched = tiny_estimator.estimate_pairs(pairs, lambda done, total: passes.append((done, total)))
    assert passes == [(2, 3), (3, 3)]
    for (view0, view1), estimate in zip(pairs, batched, strict=True):
        alone = tiny_estimator.estimate(view0, view1)
        assert estimate.flow01.shape == (*view0.shape, 2)
        assert np.allclose(estimate.flow01, alone.flow01, atol=1e-3)
        for name in ("1step", "3step", "procrustes"):
            assert np.allclose(estimate.poses[name], alone.poses[name], atol=1e-4)
    # The pairs differ, so a batch that mixed them up would fail the comparison above.
    assert not np.allclose(batched[0].poses["3step"], batched[1].poses["3step"], atol=1e-3)


def test_prepared_pairs_run_no_second_pass(tiny_estimator, monkeypatch):
    pairs = _pairs()
    hypotheses = NetworkHypotheses(tiny_estimator, ("procrustes", "3step"))
    hypotheses.prepare(pairs[:2])
    passes = []
    forward = tiny_estimator._forward
    monkeypatch.setattr(tiny_estimator, "_forward",
                        lambda chunk, *flips: passes.append(len(chunk)) or forward(chunk, *flips))
    first = hypotheses(*pairs[0])
    assert passes == [] and [h.name for h in first] == ["net-procrustes", "net-3step"]
    assert np.allclose(first[0].start_pose(), tiny_estimator.estimate(*pairs[0]).poses["procrustes"],
                       atol=1e-4)
    passes.clear()
    hypotheses(*pairs[2])  # not prepared: runs alone
    hypotheses(*pairs[0])  # taken once: runs again
    assert passes == [1, 1]


def _randomised(path, seed: int, size: str = "64x48"):
    """Tiny weights whose pose heads turn (zero-initialised last layers give identity)."""
    torch.manual_seed(seed)
    model = Flow2PoseNet(TINY_FLOW, TINY_POSE)
    for m in model.pose_heads.modules():
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.normal_(m.weight, std=1.0)
    save_weights(model, path, {"size": size})
    return path


def test_flip_averaged_poses_come_from_one_pass_and_the_refinement_runs_unflipped(
        tmp_path, monkeypatch):
    estimator = NetworkPoseEstimator(_randomised(tmp_path / "tiny.safetensors", 0))
    (view0, view1), = _pairs(2)
    plain = estimator.estimate(view0, view1)
    passes = []
    forward = estimator._forward
    monkeypatch.setattr(estimator, "_forward",
                        lambda chunk, flips=NO_FLIPS, **kw:
                        passes.append(flips) or forward(chunk, flips, **kw))
    averaged = estimator.estimate(view0, view1, ALL_FLIPS)
    assert passes == [ALL_FLIPS]
    R = averaged.poses["3step"][:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and np.linalg.det(R) > 0
    assert not np.allclose(R, plain.poses["3step"][:3, :3], atol=1e-3)
    averaged.pose(REFINED)
    assert len(passes) > 1 and all(flips == NO_FLIPS for flips in passes[1:])


def test_the_refined_pose_runs_its_passes_on_the_refinement_weights(tmp_path, monkeypatch):
    first = _randomised(tmp_path / "first.safetensors", 0)
    other = _randomised(tmp_path / "other.safetensors", 1)
    (view0, view1), = _pairs(2)
    alone = NetworkPoseEstimator(first)
    assert alone.refine_path == first and alone.refine_model is alone.model
    monkeypatch.setenv(network.REFINE_WEIGHTS_ENV, str(other))
    paired = NetworkPoseEstimator(first)
    assert paired.refine_path == other
    estimate = paired.estimate(view0, view1)
    # The first poses are the first weights' own; the passes are the other weights'.
    assert np.array_equal(estimate.poses["procrustes"], alone.estimate(view0, view1).poses["procrustes"])
    passes_by_other = NetworkPoseEstimator(other)
    expected = refine_by_reprojection(view0, view1, estimate.poses["procrustes"],
                                      lambda a, b: passes_by_other._forward([(a, b)])[0][0]["procrustes"])
    refined = estimate.pose(REFINED)
    assert np.allclose(refined, expected, atol=1e-9)
    assert not np.allclose(refined, alone.estimate(view0, view1).pose(REFINED), atol=1e-4)


def test_the_refined_pose_passes_see_large_views_decimated_to_the_network_crop(tmp_path, monkeypatch):
    # A network of 24x20 pixels: the 96x80 views' object crops are over twice that.
    estimator = NetworkPoseEstimator(_randomised(tmp_path / "tiny.safetensors", 0, "24x20"))
    (view0, view1), = _pairs(2)
    seen = []
    forward = estimator._forward
    monkeypatch.setattr(estimator, "_forward", lambda chunk, *args, **kw:
                        seen.append([v.shape for v in chunk[0]]) or forward(chunk, *args, **kw))
    estimate = estimator.estimate(view0, view1)
    factor = network.reduction_factor([view0, view1], estimator.size)
    assert factor >= 2
    refined = estimate.pose(REFINED)
    small = (-(-view0.shape[0] // factor), -(-view0.shape[1] // factor))  # ceiling: every k-th row
    assert seen[0] == [view0.shape, view1.shape] and len(seen) > 1
    assert all(shapes == [small, small] for shapes in seen[1:])
    # The same passes on the views decimated by hand give the same pose.
    expected = refine_by_reprojection(
        network.decimated(view0, factor), network.decimated(view1, factor),
        estimate.poses["procrustes"], lambda a, b: forward([(a, b)])[0][0]["procrustes"])
    assert np.allclose(refined, expected, atol=1e-9)


def test_refinement_weights_of_another_resolution_are_refused(tmp_path, monkeypatch):
    first = _randomised(tmp_path / "first.safetensors", 0)
    save_weights(Flow2PoseNet(TINY_FLOW, TINY_POSE), tmp_path / "big.safetensors", {"size": "96x64"})
    monkeypatch.setenv(network.REFINE_WEIGHTS_ENV, str(tmp_path / "big.safetensors"))
    with pytest.raises(InputError, match="big.safetensors: made for another network resolution"):
        NetworkPoseEstimator(first)


@pytest.mark.parametrize("size", ["0x0", "-64x48", "64"])
def test_weights_with_a_bad_size_are_refused(tmp_path, size):
    path = tmp_path / "w.safetensors"
    save_weights(Flow2PoseNet(TINY_FLOW, TINY_POSE), path, {"size": size})
    with pytest.raises(InputError, match=f"w.safetensors: bad 'size' in its metadata: '{size}'"):
        NetworkPoseEstimator(path)


def test_the_shipped_weights_come_with_their_refinement_weights(monkeypatch):
    monkeypatch.delenv(network.REFINE_WEIGHTS_ENV, raising=False)
    assert network.refine_weights_for(network.SHIPPED_WEIGHTS) == network.SHIPPED_REFINE_WEIGHTS
    monkeypatch.delenv(network.WEIGHTS_ENV, raising=False)
    estimator = NetworkPoseEstimator()  # the default: the shipped weights
    assert estimator.refine_path == network.SHIPPED_REFINE_WEIGHTS
    assert estimator.refine_model is not estimator.model
    assert network.refine_weights_for(Path("elsewhere.safetensors")) == Path("elsewhere.safetensors")


def test_missing_weights_are_named_with_where_their_path_came_from(tmp_path, monkeypatch):
    missing = tmp_path / "none.safetensors"
    monkeypatch.setenv(network.WEIGHTS_ENV, str(missing))
    with pytest.raises(InputError, match=r"none.safetensors \(from \$SCANALIGN_WEIGHTS\): no such weights"):
        NetworkPoseEstimator()
    monkeypatch.setenv(network.WEIGHTS_ENV, str(tmp_path))
    with pytest.raises(InputError, match=r"\(from \$SCANALIGN_WEIGHTS\): is a folder, not a weights file"):
        network.require_weights(None)
    with pytest.raises(InputError, match=r"none.safetensors: no such weights file"):
        network.require_weights(missing)   # given: no origin to name
    # Set but empty is unset, as for $SCANALIGN_REFINE_WEIGHTS: the shipped weights.
    monkeypatch.setenv(network.WEIGHTS_ENV, "")
    assert network.require_weights(None) == network.SHIPPED_WEIGHTS
    monkeypatch.setattr(network, "SHIPPED_WEIGHTS", missing)
    with pytest.raises(InputError, match="the shipped weights are missing; pass --weights or --pose none"):
        network.require_weights(None)


def test_the_refinement_weights_are_not_looked_for_where_no_refined_pose_is_asked_for(tmp_path,
                                                                                       monkeypatch):
    first = _randomised(tmp_path / "first.safetensors", 0)
    monkeypatch.setenv(network.REFINE_WEIGHTS_ENV, str(tmp_path / "none.safetensors"))
    with pytest.raises(InputError, match=r"none.safetensors \(from \$SCANALIGN_REFINE_WEIGHTS\): no such"):
        NetworkPoseEstimator(first)
    estimator = NetworkPoseEstimator(first, refine=False)
    assert estimator.refine_path == first and estimator.refine_model is estimator.model


def test_align_batches_the_odometry_pairs(tiny_estimator):
    views = cached_turntable(4, 45)
    calls = []
    align_sequence(views, AlignOptions(loop=False, joint=None),
                   NetworkHypotheses(tiny_estimator), lambda *call: calls.append(call))
    network_calls = [c for c in calls if c[0] == "network"]
    assert network_calls and network_calls[-1][1:3] == (3, 3)
    assert [c[0] for c in calls].index("network") < [c[0] for c in calls].index("pairwise")


@pytest.mark.parametrize(("weights", "card"), [("flow2pose.safetensors", "card.json"),
                                               ("refine.safetensors", "refine_card.json")])
def test_each_shipped_weights_file_is_the_one_its_card_describes(weights, card):
    folder = network.SHIPPED_WEIGHTS.parent
    described = json.loads((folder / card).read_text())
    assert weights_sha256(folder / weights) == described["sha256"]
