"""Reprojected training pairs: labels that agree with the views, drawn deterministically."""

import dataclasses

import numpy as np
import pytest

from scanalign.geometry.transforms import invert, relative_pose, rotation_angle_deg
from scanalign.io.dataset import list_scenes
from scanalign.io.pairs import read_pair
from scanalign.reproject import refine_by_reprojection, restrict_to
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
    angles, cut = [], []
    for seed in range(8):
        rep = reprojected_pair(pair, np.random.default_rng(seed))
        residual = relative_pose(rep.view0.R, rep.view0.t, rep.view1.R, rep.view1.t)
        angles.append(rotation_angle_deg(residual[:3, :3]))
        # View 0's kept pixels are its own (the cut only removes some).
        assert not (rep.view0.mask & ~pair.view0.mask).any()
        cut.append(rep.view0.mask.sum() < pair.view0.mask.sum())
        valid = rep.flow01.valid
        assert valid.sum() > 0.3 * rep.view0.mask.sum()
        # The labelled correspondence is the same surface: view 0's normal turned by the
        # residual is the reprojected view's normal at the flow's target (the labels'
        # visibility test reads ranges only).
        ys, xs = np.nonzero(valid)
        col, row = np.rint(np.stack([xs, ys], 1) + rep.flow01.flow[valid]).astype(int).T
        turned = rep.view0.normals[valid] @ residual[:3, :3].T
        cosine = np.sum(turned * rep.view1.normals[row, col], axis=1)
        assert np.median(cosine) > np.cos(np.deg2rad(5))
    assert max(angles) <= MAX_RESIDUAL_DEG + 1e-6 and max(angles) > 5
    assert any(cut) and not all(cut)


def test_a_reprojected_pair_is_what_the_refinement_would_show_the_network(pair):
    """At the estimate T_true @ residual^-1, refine_by_reprojection's pass gets the same
    reprojected view, and composing the residual gives the true pose."""
    T_true = relative_pose(pair.view0.R, pair.view0.t, pair.view1.R, pair.view1.t)
    for seed in range(4):
        rep = reprojected_pair(pair, np.random.default_rng(seed))
        residual = relative_pose(rep.view0.R, rep.view0.t, rep.view1.R, rep.view1.t)
        shown = []
        T = refine_by_reprojection(pair.view0, pair.view1, T_true @ invert(residual),
                                   lambda v0, seen, shown=shown: shown.append((v0, seen)) or np.eye(4),
                                   passes=1)
        np.testing.assert_allclose(T @ residual, T_true, atol=1e-9)
        view0, seen = shown[0]
        assert np.array_equal(seen.image, rep.view1.image) and np.array_equal(seen.depth, rep.view1.depth)
        assert np.array_equal(seen.normals, rep.view1.normals)
        # View 0 as the first pass sees it, or as the later passes cut it.
        expected = view0 if rep.view0.mask.sum() == view0.mask.sum() else restrict_to(view0, seen.mask)
        assert np.array_equal(rep.view0.depth, expected.depth)
        assert np.array_equal(rep.view0.image, pair.view0.image)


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
        assert rotation_angle_deg(b["R_gt"].double().numpy()) <= MAX_RESIDUAL_DEG + 1e-3


def test_a_share_of_the_samples_is_reprojected(tiny_dataset):
    plain = PairDataset(tiny_dataset, "train", SIZE, swap_views=True)
    half = PairDataset(tiny_dataset, "train", SIZE, swap_views=True, reprojected_fraction=0.5)
    changed = [not torch_equal(plain[i]["image1"], half[i]["image1"]) for i in range(len(plain))]
    assert any(changed) and not all(changed)


def torch_equal(a, b) -> bool:
    return a.shape == b.shape and bool((a == b).all())


def test_a_reprojection_that_keeps_too_little_leaves_the_pair_as_it_is(pair):
    # Every other pixel of every other row: no two neighbours, so no surface to render.
    isolated = np.zeros(pair.view1.shape, bool)
    isolated[::2, ::2] = True
    sparse = dataclasses.replace(pair, view1=restrict_to(pair.view1, isolated & pair.view1.mask))
    assert sparse.view1.mask.any()
    assert reprojected_pair(sparse, np.random.default_rng(0)) is sparse


def test_a_negative_seed_draws_reprojected_samples_too(tiny_dataset):
    sample = PairDataset(tiny_dataset, "train", SIZE, reprojected_fraction=1.0, seed=-5)[0]
    assert rotation_angle_deg(sample["R_gt"].double().numpy()) <= MAX_RESIDUAL_DEG + 1e-3
