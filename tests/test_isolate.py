"""Isolating the object of a real scan: the depth window, the table plane, and what they
do for `align` on a turntable seen in a room."""

import numpy as np
import pytest

from scanalign.geometry.transforms import invert, make_transform, rotation_error_deg
from scanalign.isolate import (
    Isolation,
    _without_specks,
    isolate_view,
    isolate_views,
    support_cut,
)
from scanalign.pipeline import AlignOptions, align_sequence
from tests.register.scenes import cached_turntable, in_a_room

ROOM_WINDOW = Isolation(far=5.0, remove_plane=True)
"""The blob stands about 3 from the cameras, the wall at 6, the table reaches 4.5."""


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def _view_errors_deg(result, views) -> list[float]:
    """Each view's orientation error in view 0's frame (inf: not aligned)."""
    T0 = result.T_world_from_view[0]
    errors = []
    for k, view in enumerate(views):
        if k not in result.T_world_from_view:
            errors.append(np.inf)
            continue
        rel = invert(T0) @ result.T_world_from_view[k]
        gt = make_transform(views[0].R, views[0].t) @ invert(make_transform(view.R, view.t))
        errors.append(rotation_error_deg(rel[:3, :3], gt[:3, :3]))
    return errors


@pytest.fixture(scope="module")
def room():
    """(the views as rendered, the same views in a room)."""
    views = cached_turntable(8, 45.0)
    return views, [in_a_room(v) for v in views]


class TestDepthWindow:
    def test_keeps_exactly_the_pixels_within_it(self, room):
        view = room[1][0]
        z = view.vertices()[..., 2]
        kept = isolate_view(view, Isolation(near=3.0, far=4.0)).view
        inside = view.mask & (z >= 3.0) & (z <= 4.0)
        np.testing.assert_array_equal(kept.mask, inside)
        np.testing.assert_array_equal(kept.depth[inside], view.depth[inside])
        assert not kept.normals[~inside].any()
        assert 0 < inside.sum() < view.mask.sum()

    def test_an_open_side_is_no_bound(self, room):
        view = room[1][0]
        np.testing.assert_array_equal(isolate_view(view, Isolation(near=0.0)).view.mask, view.mask)

    def test_nothing_asked_changes_nothing(self, room):
        views = room[1]
        kept, notes = isolate_views(views, Isolation())
        assert all(a is b for a, b in zip(kept, views, strict=True)) and not notes

    @pytest.mark.parametrize("near, far", [(2.0, 1.0), (1.0, 1.0), (-1.0, None), (None, float("nan"))])
    def test_refuses_a_window_that_is_not_one(self, near, far):
        with pytest.raises(ValueError):
            Isolation(near=near, far=far)


@pytest.fixture(scope="module")
def scene():
    """A floor plane 2 below the camera, a ball standing on it, a lump beneath it."""
    rng = np.random.default_rng(3)
    floor = np.column_stack([rng.uniform(-3, 3, 4000), np.full(4000, 2.0), rng.uniform(2, 8, 4000)])
    floor[:, 1] += rng.normal(0, 0.005, 4000)
    ball = rng.normal(size=(3000, 3))
    ball = ball / np.linalg.norm(ball, axis=1, keepdims=True) * 0.8 + [0.0, 1.2, 5.0]
    beneath = rng.uniform(-1, 1, (500, 3)) * [1, 0.2, 1] + [0.0, 2.6, 6.0]
    return floor, ball, beneath


class TestPlaneCut:
    def test_removes_the_support_and_what_lies_beyond_it(self, scene):
        floor, ball, beneath = scene
        cut, planes = support_cut(np.vstack([floor, ball, beneath]), 0.03, np.random.default_rng(0), 0.1)
        assert planes == 1
        n_floor, n_ball = len(floor), len(ball)
        assert cut[:n_floor].mean() > 0.99
        assert cut[n_floor:n_floor + n_ball].mean() < 0.02  # the ball's foot touches the floor
        assert cut[n_floor + n_ball:].all()

    def test_the_same_seed_cuts_the_same_points(self, scene):
        points = np.vstack(scene)
        a, b = (support_cut(points, 0.03, np.random.default_rng(5), 0.1)[0] for _ in range(2))
        np.testing.assert_array_equal(a, b)

    def test_no_plane_big_enough_cuts_nothing(self, scene):
        _, ball, _ = scene
        cut, planes = support_cut(ball, 0.03, np.random.default_rng(0), 0.1)
        assert not cut.any() and planes == 0


    def test_a_table_with_the_floor_beyond_it_is_removed_after_the_floor(self):
        # The floor past the table's edge lies beyond the table: the table is a support
        # only once the floor is gone.
        rng = np.random.default_rng(4)
        table = np.column_stack([rng.uniform(-1, 1, 5000), np.full(5000, 1.0), rng.uniform(2, 4, 5000)])
        floor = np.column_stack([rng.uniform(-2, 2, 4000), np.full(4000, 1.8), rng.uniform(4.5, 7, 4000)])
        for plane in (table, floor):
            plane[:, 1] += rng.normal(0, 0.01, len(plane))  # half the threshold
        ball = rng.normal(size=(1500, 3))
        ball = ball / np.linalg.norm(ball, axis=1, keepdims=True) * 0.4 + [0.0, 0.6, 3.0]
        cut, planes = support_cut(np.vstack([table, floor, ball]), 0.02, np.random.default_rng(0), 0.1)
        assert planes == 2
        assert cut[:9000].mean() > 0.999  # not a speck of either left to stretch the crop
        assert cut[9000:].mean() < 0.05

    def test_the_rim_of_a_rounded_object_is_no_support(self, scene):
        _, ball, _ = scene
        front = ball[ball[:, 2] < 5.0]  # the side a camera at the origin sees
        cut, planes = support_cut(front, 0.03, np.random.default_rng(0), 0.1)
        assert planes == 0 and not cut.any()


class TestNotes:
    def test_specks_apart_from_the_object_are_dropped(self):
        keep = np.zeros((40, 40), bool)
        keep[5:30, 5:30] = True
        keep[35, 35:37] = True
        cleaned = _without_specks(keep)
        assert cleaned[5:30, 5:30].all() and not cleaned[35, 35:37].any()

    def test_a_window_that_removes_nothing_and_a_view_without_a_plane_are_named(self, room):
        views, _ = room
        _, notes = isolate_views(views[:2], Isolation(far=100.0, remove_plane=True))
        assert any("removed no pixel of any view" in n for n in notes)
        assert any("found no plane under the object in view(s) 0, 1" in n for n in notes)


class TestRoom:
    def test_the_room_is_cut_away_and_the_object_kept(self, room):
        views, in_room = room
        for view, seen, isolated in zip(views, in_room, isolate_views(in_room, ROOM_WINDOW)[0],
                                        strict=True):
            assert seen.mask.all() and not view.mask.all()  # the room fills the image
            assert _iou(isolated.mask, view.mask) > 0.98

    def test_align_in_the_room_recovers_the_poses_of_the_object_alone(self, room):
        views, in_room = room
        classical = AlignOptions(gt_world=False)
        alone = _view_errors_deg(align_sequence(views, classical, lambda v0, v1: []), views)
        isolated = _view_errors_deg(
            align_sequence(isolate_views(in_room, ROOM_WINDOW)[0], classical, lambda v0, v1: []), views)
        as_seen = _view_errors_deg(align_sequence(in_room, classical, lambda v0, v1: []), views)
        np.testing.assert_allclose(isolated, alone, atol=0.02)
        # The room, which stands still while the object turns, holds the views back.
        assert max(as_seen) > 2 * max(isolated)
