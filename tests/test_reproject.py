"""Reprojection of a view into another camera, and re-estimation on it."""

import cv2
import numpy as np
import pytest

from scanalign.geometry.transforms import invert
from scanalign.register import ScanCloud
from scanalign.register.icp import refine_icp
from scanalign.register.options import IcpOptions
from scanalign.reproject import (
    REFINE_PASSES,
    range_image_mesh,
    refine_by_reprojection,
    reproject_view,
    restrict_to,
)
from scanalign.scan import View
from tests.register.scenes import cached_turntable, gt_T_1_from_0, intrinsics, perturbed, pose_errors


@pytest.fixture(scope="module")
def views():
    return cached_turntable(2, 30, start_deg=20)


def _interior(mask: np.ndarray) -> np.ndarray:
    """Pixels whose 8 neighbours are valid too (away from the silhouette)."""
    inner = mask.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            inner &= np.roll(np.roll(mask, dy, 0), dx, 1)
    return inner


def test_reprojection_into_its_own_camera_reproduces_the_view(views):
    view = views[0]
    seen = reproject_view(view, np.eye(4), view.K, view.shape)
    inner = _interior(view.mask)
    # Each ray passes exactly through a mesh vertex here, where Embree may slip between
    # the triangles; a few such pixels are missed.
    assert seen.mask[inner].mean() > 0.98
    inner &= seen.mask
    assert seen.depth[inner] == pytest.approx(view.depth[inner], rel=1e-4)
    assert np.abs(seen.image[inner].astype(int) - view.image[inner]).max() <= 1
    assert np.sum(seen.normals[inner] * view.normals[inner], axis=1).min() > 0.999
    # The background is the view's own.
    assert np.array_equal(seen.image[~view.mask], view.image[~view.mask])


def test_reprojection_at_the_true_pose_lands_on_the_other_view(views):
    view0, view1 = views
    T_gt = gt_T_1_from_0(view0, view1)

    def depth_error(T_1_from_0):
        seen = reproject_view(view1, invert(T_1_from_0), view0.K, view0.shape)
        both = seen.mask & view0.mask
        assert both.sum() > 0.3 * view0.mask.sum()
        return float(np.median(np.abs(seen.depth[both] - view0.depth[both]) / view0.depth[both]))

    assert depth_error(T_gt) < 0.002
    assert depth_error(perturbed(T_gt, view0, 8.0)) > 5 * depth_error(T_gt)


def test_depth_edges_are_not_bridged():
    K = intrinsics(40, 30)
    depth = np.full((30, 40), 2.0, np.float32)
    depth[:, 20:] = 3.0  # a step of 1 at 2 m: no surface joins the halves
    normals = np.zeros((30, 40, 3), np.float32)
    normals[..., 2] = -1
    view = View(image=np.zeros((30, 40), np.uint8), depth=depth, normals=normals, K=K)
    _, faces, pixels = range_image_mesh(view)
    columns = (pixels % 40)[faces]
    assert np.all((columns < 20).all(axis=1) | (columns >= 20).all(axis=1))
    assert len(faces) == 2 * 29 * (19 + 19)  # every cell inside each half is joined


def test_refinement_composes_the_residual_onto_the_pose(views):
    view0, view1 = views
    T_gt = gt_T_1_from_0(view0, view1)

    def icp_pass(v0: View, seen: View) -> np.ndarray:
        """A one-pass estimator that is right for small residuals: ICP from the identity."""
        source = ScanCloud.from_view(v0)
        return refine_icp(source, ScanCloud.from_view(seen, source.size), np.eye(4),
                          IcpOptions()).T_1_from_0

    start = perturbed(T_gt, view0, 6.0, shift=0.02)
    refined = refine_by_reprojection(view0, view1, start, icp_pass)
    assert pose_errors(start, T_gt)[0] > 5.0
    rotation, translation = pose_errors(refined, T_gt)
    assert rotation < 0.3 and translation < 0.005


def test_passes_after_the_first_see_view0_only_where_the_reprojection_has_data(views):
    view0, view1 = views
    T_gt = gt_T_1_from_0(view0, view1)
    given = []
    turn = perturbed(np.eye(4), view0, 1.0)  # far from converged: another pass follows

    def record(v0: View, seen: View) -> np.ndarray:
        given.append((v0, seen))
        return turn if len(given) < REFINE_PASSES else np.eye(4)

    refine_by_reprojection(view0, view1, T_gt, record)
    assert len(given) == REFINE_PASSES == 4
    (first, _), (cut, seen) = given[:2]
    assert first is view0 and given[2][0] is not view0
    # A 30-degree step: view 0 shows surface that view 1 never saw, and it is cut away.
    assert cut.mask.sum() < 0.95 * view0.mask.sum()
    assert np.array_equal(cut.mask, view0.mask & seen.mask)
    assert not cut.normals[~cut.mask].any()
    assert np.array_equal(cut.depth[cut.mask], view0.depth[cut.mask])
    assert np.array_equal(cut.image, view0.image)


def test_refinement_stops_when_the_cut_leaves_too_little_of_view0(views):
    view0, view1 = views
    T_gt = gt_T_1_from_0(view0, view1)
    seen = reproject_view(view1, invert(T_gt), view0.K, view0.shape)
    # View 0 kept only where view 1's reprojection is not (and 3 pixels off it).
    apart = restrict_to(view0, cv2.dilate(seen.mask.astype(np.uint8), np.ones((7, 7), np.uint8)) == 0)
    assert apart.mask.any()
    turn = perturbed(np.eye(4), view0, 1.0)
    calls = []

    def one_pass(v0: View, seen: View) -> np.ndarray:
        calls.append(v0)
        return turn

    refined = refine_by_reprojection(apart, view1, T_gt, one_pass)
    # The first pass runs on the whole view; the cut for the second would hold no pixel.
    assert len(calls) == 1 and calls[0] is apart
    assert np.allclose(refined, T_gt @ turn)


def _never(view0, seen):
    raise AssertionError("estimated on an empty reprojection")


def test_refinement_stops_when_the_pose_leaves_the_view(views):
    view0, view1 = views
    away = np.eye(4)
    away[2, 3] = 50.0  # T_1_from_0 that puts view 1's points 50 m behind camera 0
    assert not reproject_view(view1, invert(away), view0.K, view0.shape).mask.any()
    assert np.array_equal(refine_by_reprojection(view0, view1, away, _never), away)


def test_refinement_of_an_empty_view_does_nothing(views):
    view0, view1 = views
    empty = View(image=view1.image, depth=np.zeros_like(view1.depth), normals=view1.normals,
                 K=view1.K)
    assert np.array_equal(refine_by_reprojection(view0, empty, np.eye(4), _never), np.eye(4))
