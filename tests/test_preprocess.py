import dataclasses

import numpy as np
import pytest

from scanalign.geometry.transforms import apply, make_transform, random_rotation
from scanalign.preprocess import (
    decimated,
    flow_to_full,
    flow_to_network,
    object_crop,
    prepare_pair,
    reduction_factor,
    unit_cube_normalisation,
)
from tests.conftest import sphere_view


def test_unit_cube_puts_ninety_percent_of_both_clouds_in_the_cube():
    rng = np.random.default_rng(0)
    p0 = rng.normal(size=(5000, 3)) * [0.2, 0.1, 0.05] + [1, 2, 3]
    p1 = rng.normal(size=(4000, 3)) * 0.3 - 4
    norm = unit_cube_normalisation(p0, p1)
    inside = np.concatenate([
        np.abs(norm.scale * (p0 - norm.centroid0)).max(1),
        np.abs(norm.scale * (p1 - norm.centroid1)).max(1)]) <= 0.45 + 1e-9
    assert abs(inside.mean() - 0.9) < 0.01


def test_inverse_pose_mapping_recovers_known_raw_pose_exactly():
    rng = np.random.default_rng(1)
    T_1_from_0 = make_transform(random_rotation(rng), rng.normal(size=3))
    p0 = rng.normal(size=(500, 3)) + [0, 0, 3]
    p1 = apply(T_1_from_0, p0)
    norm = unit_cube_normalisation(p0, p1)
    q0, q1 = norm.scale * (p0 - norm.centroid0), norm.scale * (p1 - norm.centroid1)
    # The pose in normalised space, solved from the normalised points exactly (Kabsch).
    c0, c1 = q0.mean(0), q1.mean(0)
    U, _, Vt = np.linalg.svd((q0 - c0).T @ (q1 - c1))
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T_norm = make_transform(R, c1 - R @ c0)
    assert np.allclose(norm.pose_to_raw(T_norm), T_1_from_0, atol=1e-9)
    assert np.allclose(norm.pose_to_normalised(T_1_from_0), T_norm, atol=1e-9)


def test_flow_mapped_into_the_crop_and_back_is_unchanged():
    view = sphere_view(width=120, height=90)
    crop = object_crop([view.mask], (40, 32))
    assert crop.width / crop.height == 40 / 32
    flow_full = np.zeros((90, 120, 2), np.float32)
    flow_full[..., 0], flow_full[..., 1] = 6.0, -3.0
    flow_net, valid = flow_to_network(flow_full, view.mask, crop)
    sx, sy = crop.scale
    assert np.allclose(flow_net[valid], [6 * sx, -3 * sy])
    back = flow_to_full(flow_net, crop, (90, 120))
    inner = view.mask & (np.linalg.norm(view.vertices() - [0, 0, 1.4], axis=-1) < 0.5)
    assert np.allclose(back[inner], [6.0, -3.0], atol=1e-4)


def test_prepared_pair_is_in_the_unit_cube_at_network_size():
    v0, v1 = sphere_view(), sphere_view(centre=(0.2, 0.1, 2.3), seed=3)
    pair = prepare_pair(v0, v1, (40, 32))
    assert pair.image.shape == (2, 1, 32, 40) and pair.vertices.shape == (2, 3, 32, 40)
    valid = pair.mask[:, 0] > 0
    pts = pair.vertices.transpose(0, 2, 3, 1)[valid]
    assert 0.8 < (np.abs(pts).max(1) <= 0.45).mean() < 1.0
    assert not pair.vertices.transpose(0, 2, 3, 1)[~valid].any()


def test_a_decimated_view_keeps_its_points_where_they_were():
    view = sphere_view(width=120, height=90)
    small = decimated(view, 3)
    assert small.shape == (30, 40) and small.image.shape == (30, 40)
    # Its intrinsics put every kept pixel's point where the full view had it.
    assert np.allclose(small.vertices(), view.vertices()[::3, ::3], atol=1e-6)
    assert np.array_equal(small.normals, view.normals[::3, ::3])
    assert decimated(view, 1) is view


def test_the_reduction_keeps_every_object_crop_at_least_at_network_size():
    view = sphere_view(width=120, height=90)
    crop = object_crop([view.mask], (20, 16))
    factor = reduction_factor([view], (20, 16))
    assert factor == int(min(crop.width / 20, crop.height / 16)) and factor >= 2
    small = object_crop([decimated(view, factor).mask], (20, 16))
    assert small.width >= 20 - 1 and small.height >= 16 - 1  # within a pixel of the grid
    assert reduction_factor([view], (120, 90)) == 1  # a crop below the network size
    empty = dataclasses.replace(view, depth=np.zeros_like(view.depth))
    assert reduction_factor([view, empty], (20, 16)) == 1
    assert reduction_factor([view], (20, 16)) == factor  # `view` itself untouched


def test_a_decimation_factor_below_one_is_refused():
    with pytest.raises(ValueError, match="at least 1, got 0"):
        decimated(sphere_view(), 0)
