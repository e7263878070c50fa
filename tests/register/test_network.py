"""NetworkEstimate: the refined pose is computed only when ICP starts from it, and only
after FPFH + RANSAC."""

import numpy as np

from scanalign.register.network import REFINED, NetworkEstimate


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
