"""Rendered pairs: flows geometrically exact, occlusion exact, normals, light modes."""

from __future__ import annotations

import numpy as np
import pytest

from scanalign.geometry.camera import normal_map, project, vertex_map
from scanalign.geometry.raycast import MeshCaster
from scanalign.geometry.transforms import relative_pose
from scanalign.synth.objects import build_mesh, find_object
from scanalign.synth.pair import render_pair
from scanalign.synth.render import Realism
from scanalign.synth.sampling import PairOptions

OPTIONS = PairOptions(width=96, height=72, min_angle=30, max_angle=60)
OBJECTS = ("knot-00", "vase-00", "rock-00", "animal-00")


@pytest.fixture(scope="module")
def casters():
    return {name: MeshCaster(*build_mesh(find_object(name))) for name in OBJECTS}


@pytest.fixture(scope="module")
def pairs(casters):
    return [render_pair(name, k, OPTIONS, caster=casters[name])
            for k, name in enumerate(OBJECTS)]


def _bilinear(vertices: np.ndarray, mask: np.ndarray, xy: np.ndarray):
    """Sample (H, W, 3) at (N, 2) pixel positions; ok where all 4 neighbours are valid and
    their ranges agree (no depth edge inside the cell)."""
    h, w = mask.shape
    x0 = np.clip(np.floor(xy[:, 0]).astype(int), 0, w - 2)
    y0 = np.clip(np.floor(xy[:, 1]).astype(int), 0, h - 2)
    fx, fy = (xy[:, 0] - x0)[:, None], (xy[:, 1] - y0)[:, None]
    corners = [(y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)]
    ok = np.all([mask[c] for c in corners], axis=0)
    ranges = np.stack([np.linalg.norm(vertices[c], axis=1) for c in corners])
    ok &= ranges.max(0) - ranges.min(0) < 0.03 * ranges.mean(0)
    v = [vertices[c] for c in corners]
    sample = (v[0] * (1 - fx) + v[1] * fx) * (1 - fy) + (v[2] * (1 - fx) + v[3] * fx) * fy
    return sample, ok


@pytest.mark.parametrize("direction", ["01", "10"])
def test_flow_moves_points_to_where_the_pose_puts_them(pairs, direction):
    for pair in pairs:
        a, b = (pair.view0, pair.view1) if direction == "01" else (pair.view1, pair.view0)
        field = pair.flow01 if direction == "01" else pair.flow10
        T = relative_pose(a.R, a.t, b.R, b.t)
        ys, xs = np.nonzero(field.valid)
        Va = vertex_map(a.depth, a.K)[ys, xs].astype(np.float64)
        Xb = Va @ T[:3, :3].T + T[:3, 3]
        target = np.stack([xs, ys], 1) + field.flow[ys, xs]
        # flow agrees with the pose (to the depth PNG's quantisation) ...
        assert np.abs(project(Xb, b.K) - target).max() < 0.05
        # ... and the other view's surface is really there (not occluded, not elsewhere)
        Vb, ok = _bilinear(vertex_map(b.depth, b.K), b.mask, target)
        assert ok.mean() > 0.5
        err = np.linalg.norm(Vb[ok] - Xb[ok], axis=1) / np.linalg.norm(Xb[ok], axis=1)
        assert np.median(err) < 1e-3
        assert np.quantile(err, 0.95) < 0.005


def test_occluded_points_are_dense_but_not_sparse(pairs, casters):
    occluded_total = 0
    for pair, name in zip(pairs, OBJECTS):
        sparse, dense = pair.flow01.valid, pair.flowdense01.valid
        assert not (sparse & ~dense).any()
        assert np.array_equal(dense, pair.view0.mask)
        np.testing.assert_array_equal(pair.flow01.flow[sparse], pair.flowdense01.flow[sparse])
        a, b = pair.view0, pair.view1
        h, w = b.shape
        # every view-0 point, in the object frame, and camera 1's centre there
        R_wo = np.array(pair.extra["R_world_from_object"])
        points = (vertex_map(a.depth, a.K).astype(np.float64) - a.t) @ a.R @ R_wo
        centre = -(b.R @ R_wo).T @ b.t
        to_point = points - centre
        dist = np.linalg.norm(to_point, axis=-1)
        first = casters[name].cast(centre, (to_point / np.maximum(dist, 1e-9)[..., None])
                                   .reshape(-1, 3)).t.reshape(h, w)
        T = relative_pose(a.R, a.t, b.R, b.t)
        uv = project(vertex_map(a.depth, a.K).astype(np.float64) @ T[:3, :3].T + T[:3, 3], b.K)
        inside = dense & (uv[..., 0] > 0) & (uv[..., 0] < w - 1) & (uv[..., 1] > 0) & (uv[..., 1] < h - 1)
        # points rebuilt from float32 depth sit slightly off the surface: allow slack
        hidden = first < dist * (1 - 2e-3)
        assert (~hidden)[inside & sparse].mean() > 0.99
        dropped = inside & ~sparse
        assert hidden[dropped].mean() > 0.97
        occluded_total += dropped.sum()
    assert occluded_total > 50


def test_rendered_normals_agree_with_depth_normals(pairs):
    for pair in pairs:
        view = pair.view0
        from_depth = normal_map(vertex_map(view.depth, view.K), view.mask)
        both = view.mask & (np.linalg.norm(from_depth, axis=-1) > 0.5)
        cos = np.sum(from_depth[both] * view.normals[both], axis=1)
        assert np.median(np.degrees(np.arccos(np.clip(cos, -1, 1)))) < 4
        assert (view.normals[view.mask][:, 2] < 0.05).mean() > 0.98  # towards the camera


def _brightness_error(pair) -> float:
    """mean |I0(x) - I1(x + F01)| over sparse pixels, nearest-pixel lookup."""
    ys, xs = np.nonzero(pair.flow01.valid)
    target = np.rint(np.stack([xs, ys], 1) + pair.flow01.flow[ys, xs]).astype(int)
    h, w = pair.view1.shape
    target[:, 0] = np.clip(target[:, 0], 0, w - 1)
    target[:, 1] = np.clip(target[:, 1], 0, h - 1)
    i0 = pair.view0.image[ys, xs].astype(float)
    i1 = pair.view1.image[target[:, 1], target[:, 0]].astype(float)
    return float(np.abs(i0 - i1).mean())


def test_consistent_light_keeps_brightness_inconsistent_breaks_it(casters):
    errors = {}
    for mode in ("consistent", "inconsistent"):
        options = PairOptions(width=64, height=48, min_angle=30, max_angle=60, light=mode)
        errors[mode] = np.mean([
            _brightness_error(render_pair(name, 100 + k, options, caster=casters[name]))
            for k, name in enumerate(OBJECTS * 2)])
    assert errors["consistent"] < 0.6 * errors["inconsistent"], errors


def test_pair_carries_poses_light_and_description(pairs):
    pair = pairs[0]
    for view in (pair.view0, pair.view1):
        assert view.has_pose and view.light_pos is not None
        assert view.image.dtype == np.uint8 and view.image.shape == (72, 96)
    assert 30 <= pair.extra["angle_deg"] <= 60
    assert pair.extra["object"] == "knot-00"


def test_same_seed_same_pair(casters):
    a = render_pair("rock-00", 5, OPTIONS, caster=casters["rock-00"])
    b = render_pair("rock-00", 5, OPTIONS)
    np.testing.assert_array_equal(a.view1.image, b.view1.image)
    np.testing.assert_array_equal(a.flow10.flow, b.flow10.flow)


def test_realism_removes_and_perturbs_depth_but_not_flow(casters):
    clean = render_pair("rock-00", 7, OPTIONS, caster=casters["rock-00"])
    noisy = render_pair("rock-00", 7, OPTIONS, Realism(depth_noise=0.01, grazing_deg=70,
                                                       dropout=0.1), caster=casters["rock-00"])
    kept = noisy.view0.mask
    assert kept.sum() < 0.9 * clean.view0.mask.sum()
    assert not (kept & ~clean.view0.mask).any()
    assert np.abs(noisy.view0.depth[kept] - clean.view0.depth[kept]).max() > 1e-3
    both = noisy.flow01.valid
    assert not (both & ~clean.flow01.valid).any()
    np.testing.assert_array_equal(noisy.flow01.flow[both], clean.flow01.flow[both])
