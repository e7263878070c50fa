"""Pair metrics against hand-computed values on constructed cases."""

import math

import numpy as np
import pytest

from scanalign.evaluate.metrics import (
    FAILED,
    flow_errors,
    pose_errors,
    recall_curve,
    recall_pct,
    step_bin,
)
from scanalign.geometry.transforms import axis_angle_to_matrix, make_transform

POINTS = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


class TestPoseErrors:
    def test_identity_gives_zero(self):
        e = pose_errors(np.eye(4), np.eye(4), POINTS, size=2.0, cube_scale=0.3)
        assert e.rre_deg == pytest.approx(0.0, abs=1e-4)
        assert (e.ae, e.ae_cube, e.ae_pct, e.te, e.te_pct) == (0.0, 0.0, 0.0, 0.0, 0.0)
        assert not e.failed

    def test_ten_degree_rotation(self):
        T = make_transform(axis_angle_to_matrix(np.array([0, 0, 1.0]), math.radians(10)), np.zeros(3))
        e = pose_errors(T, np.eye(4), POINTS, size=2.0, cube_scale=0.3)
        assert e.rre_deg == pytest.approx(10.0, abs=1e-6)
        # chord of a 10-degree arc: 2 r sin(5 deg) for r = 1, 1, 2 and 0 on the axis
        chord = 2 * math.sin(math.radians(5))
        assert e.ae == pytest.approx((chord + chord + 2 * chord + 0) / 4)
        assert e.ae_cube == pytest.approx(0.3 * e.ae)
        assert e.ae_pct == pytest.approx(100 * e.ae / 2.0)
        assert e.te == 0.0

    def test_shift_gives_translation_and_alignment_error(self):
        e = pose_errors(make_transform(np.eye(3), [0.03, 0.04, 0]), np.eye(4), POINTS, 1.0, 2.0)
        assert (e.te, e.ae, e.ae_cube, e.te_pct) == pytest.approx((0.05, 0.05, 0.1, 5.0))
        assert e.rre_deg == pytest.approx(0.0, abs=1e-4)

    def test_failed_is_infinite(self):
        assert FAILED.failed and math.isinf(FAILED.ae_cube)


class TestRecall:
    def test_strict_level_needs_rotation_and_alignment(self):
        good = pose_errors(np.eye(4), np.eye(4), POINTS, 2.0, 1.0)
        shifted = pose_errors(make_transform(np.eye(3), [0.1, 0, 0]), np.eye(4), POINTS, 2.0, 1.0)
        errors = [good, shifted, FAILED, good]
        assert recall_pct(errors, 2.0, 1.0) == 50.0      # shifted: AE 5 % of size
        assert recall_pct(errors, 2.0) == 75.0           # rotation alone: only the failure misses
        assert recall_pct([], 2.0) == 0.0

    def test_curve(self):
        curve = recall_curve(np.array([1.0, 3.0, math.inf, 10.0]), np.array([0.5, 2.0, 5.0, 20.0]))
        assert curve.tolist() == [0.0, 25.0, 50.0, 75.0]


@pytest.mark.parametrize("angle, expected", [(0.0, 15), (22.4, 15), (22.5, 30), (44.0, 45),
                                             (52.6, 60), (74.9, 60), (75.0, 90), (170.0, 90)])
def test_step_bin(angle, expected):
    assert step_bin(angle) == expected


class TestFlowErrors:
    def test_shifted_flow(self):
        gt = np.zeros((4, 5, 2), np.float32)
        gt[..., 0] = 1.0
        sparse = np.zeros((4, 5), bool)
        sparse[:2] = True
        dense = np.ones((4, 5), bool)
        flow = gt.copy()
        flow[:2] += np.array([3.0, 4.0])        # visible pixels off by 5 px
        flow[2:] += np.array([0.6, 0.8])        # occluded pixels off by 1 px
        e = flow_errors(flow, gt, sparse, gt, dense)
        assert e.epe_visible == pytest.approx(5.0)
        assert e.epe_occluded == pytest.approx(1.0)
        assert e.fl_visible == 100.0 and e.fl_occluded == 0.0

    def test_without_dense_or_valid_pixels(self):
        flow = np.zeros((2, 2, 2))
        e = flow_errors(flow, flow, np.zeros((2, 2), bool))
        assert e == type(e)(None, None, None, None)
