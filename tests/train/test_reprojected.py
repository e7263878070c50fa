"""Reprojected training pairs: labels that agree with the views, drawn deterministically."""

import numpy as np
import pytest

from scanalign.geometry.transforms import invert, relative_pose, rotation_angle_deg
from scanalign.io.dataset import list_scenes
from scanalign.io.pairs import read_pair
from scanalign.train.data import PairDataset
from scanalign.train.reprojected import MAX_RESIDUAL_DEG, reprojected_pair, rigid_flow
from tests.train.conftest import SIZE


@pytest.fixture(scope="module")
def pair(tiny_dataset):
    return read_pair(list_scenes(tiny_dataset, "train")[0])


def test_rigid_flow_at_the_true_pose_is_the_rendered_flow(pair):
    T = relative_pose(pair.view0.R, pair.view0.t, pair.view1.R, pair.view1.t)
    sparse, dense = rigid_flow(pair.view0, T, pair.view1)
    both = sparse.valid & pair.flow01.valid
    # Depth-test visibility against the renderer's ray test: nearly the same pixels.
    assert both.sum() >= 0.9 * max(pair.flow01.valid.sum(), sparse.valid.sum())
    assert np.abs(sparse.flow[both] - pair.flow01.flow[both]).max() < 0.01
    assert np.array_equal(dense.valid, pair.flowdense01.valid)


def test_a_reprojected_pairs_pose_and_flow_match_its_views(pair):
    for seed in range(6):
        rep = reprojected_pair(pair, np.random.default_rng(seed))
        residual = relative_pose(rep.view0.R, rep.view0.t, rep.view1.R, rep.view1.t)
        assert rotation_angle_deg(residual[:3, :3]) <= MAX_RESIDUAL_DEG + 1e-6
        # View 0's kept pixels are its own (the cut only removes some).
        assert not (rep.view0.mask & ~pair.view0.mask).any()
        valid = rep.flow01.valid
        assert valid.sum() > 0.3 * rep.view0.mask.sum()
        # The labelled correspondence is the same surface point: view 0's point moved by
        # the residual lies on the reprojected view's ray through the flow's target.
        ys, xs = np.nonzero(valid)
        moved = rep.view0.vertices()[valid] @ residual[:3, :3].T + residual[:3, 3]
        target = (np.stack([xs, ys], 1) + rep.flow01.flow[valid])
        col, row = np.rint(target).astype(int).T
        measured = rep.view1.vertices()[row, col]
        gap = np.linalg.norm(moved - measured, axis=1) / np.linalg.norm(moved, axis=1)
        assert np.median(gap) < 0.01


def test_the_reprojected_view_is_view_1_seen_from_near_camera_0(pair):
    rep = reprojected_pair(pair, np.random.default_rng(0))
    # Its points, taken back to view 1's frame, lie on view 1's rays at view 1's range.
    T_true = relative_pose(pair.view0.R, pair.view0.t, pair.view1.R, pair.view1.t)
    residual = relative_pose(rep.view0.R, rep.view0.t, rep.view1.R, rep.view1.t)
    T_1_from_seen = T_true @ invert(residual)
    in_view1 = rep.view1.points().astype(np.float64) @ T_1_from_seen[:3, :3].T + T_1_from_seen[:3, 3]
    uv = in_view1 @ pair.view1.K.T
    col, row = np.rint(uv[:, :2] / uv[:, 2:]).astype(int).T
    h, w = pair.view1.shape
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    ranges = pair.view1.depth[row[inside], col[inside]]
    found = np.linalg.norm(in_view1[inside], axis=1)
    hit = ranges > 0
    assert hit.mean() > 0.9
    assert np.median(np.abs(ranges[hit] - found[hit]) / ranges[hit]) < 0.01


def test_the_dataset_draws_its_reprojected_samples_by_index(tiny_dataset):
    plain = PairDataset(tiny_dataset, "train", SIZE)
    mixed = PairDataset(tiny_dataset, "train", SIZE, reprojected_fraction=1.0, seed=3)
    again = PairDataset(tiny_dataset, "train", SIZE, reprojected_fraction=1.0, seed=3)
    none = PairDataset(tiny_dataset, "train", SIZE, reprojected_fraction=0.0, seed=3)
    for index in range(len(plain)):
        a, b, c, d = plain[index], mixed[index], again[index], none[index]
        assert all(torch_equal(a[k], d[k]) for k in a)
        assert all(torch_equal(b[k], c[k]) for k in b)
        assert not torch_equal(a["image1"], b["image1"])
        angle = np.degrees(np.arccos(np.clip((np.trace(b["R_gt"].numpy()) - 1) / 2, -1, 1)))
        assert angle <= MAX_RESIDUAL_DEG + 1e-3


def torch_equal(a, b) -> bool:
    return a.shape == b.shape and bool((a == b).all())
