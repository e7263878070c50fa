"""The compared methods: failures are results, shared work is charged, SIFT + RANSAC."""

import time

import numpy as np
import pytest

from scanalign.evaluate.methods import (
    METHOD_NAMES,
    METHODS,
    Method,
    MethodFailure,
    PairContext,
    run_method,
    sift_ransac,
)
from scanalign.net.flips import NO_FLIPS
from scanalign.register.network import NetworkEstimate
from scanalign.scan import View
from tests.conftest import sphere_view


def textured_view() -> View:
    """A sphere with a smooth blob texture (SIFT needs structure at several scales)."""
    view = sphere_view(160, 128, radius=0.8)
    ys, xs = np.mgrid[0:128, 0:160]
    rng = np.random.default_rng(1)
    image = np.zeros((128, 160))
    for cx, cy, s in zip(rng.uniform(0, 160, 60), rng.uniform(0, 128, 60), rng.uniform(2, 6, 60)):
        image += np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2 * s * s))
    view.image = np.clip(255 * image / image.max(), 0, 255).astype(np.uint8)
    return view


def context(view: View | None = None) -> PairContext:
    view = view or sphere_view()
    return PairContext(view, view, None, seed=0)


def test_the_default_set():
    assert METHOD_NAMES == ("net-1step", "net-3step", "net-procrustes", "net-refined",
                            "net-1step+icp", "net-3step+icp", "net-procrustes+icp",
                            "net-refined+icp", "net-3step-flipavg", "net-procrustes-flipavg",
                            "scanalign", "fpfh-ransac+icp", "icp",
                            "sift-ransac", "sift-ransac+icp")


def test_an_exception_is_a_failure_not_a_crash():
    def broken(ctx):
        raise RuntimeError("boom")

    run = run_method(Method("broken", broken), context())
    assert run.T_1_from_0 is None and "boom" in run.error


def test_a_non_finite_pose_is_a_failure():
    run = run_method(Method("nan", lambda ctx: np.full((4, 4), np.nan)), context())
    assert run.T_1_from_0 is None and run.error == "non-finite pose"


def test_network_methods_without_a_network_fail():
    run = run_method(Method("net", lambda ctx: ctx.network().poses["3step"], True), context())
    assert run.T_1_from_0 is None and "no network" in run.error


def test_shared_work_is_charged_to_every_user():
    ctx = context()

    def slow_shared(c):
        return c.shared("slow", lambda: time.sleep(0.05) or np.eye(4))

    first = run_method(Method("a", slow_shared), ctx)
    second = run_method(Method("b", slow_shared), ctx)       # cached, still charged
    alone = run_method(Method("c", lambda c: np.eye(4)), ctx)
    assert first.seconds >= 0.05 and second.seconds >= 0.05 and alone.seconds < 0.01


class SlowRefinement:
    """An estimator whose refined pose takes 0.05 s; counts the refinements."""

    def __init__(self):
        self.refinements = 0

    def estimate(self, view0: View, view1: View, flips=NO_FLIPS) -> NetworkEstimate:
        poses = {name: np.eye(4) for name in ("1step", "3step", "procrustes")}
        return NetworkEstimate(poses, np.zeros((*view0.shape, 2)), view0.mask, self._refine)

    def _refine(self, T: np.ndarray) -> np.ndarray:
        self.refinements += 1
        time.sleep(0.05)
        return T


def test_the_refined_pose_is_computed_once_and_charged_to_every_method_using_it():
    view = sphere_view()
    estimator = SlowRefinement()
    ctx = PairContext(view, view, estimator, seed=0)
    seconds = {name: run_method(METHODS[name], ctx).seconds
               for name in ("net-refined", "net-refined+icp", "scanalign", "net-procrustes")}
    assert estimator.refinements == 1
    assert seconds["net-refined"] >= 0.05 and seconds["net-refined+icp"] >= 0.05
    # scanalign refines only when ICP from Procrustes fails, which it does not here.
    assert seconds["scanalign"] < 0.05 and seconds["net-procrustes"] < 0.05


def test_sift_ransac_on_identical_views_is_the_identity():
    view = textured_view()
    T = sift_ransac(view, view, size=1.0, seed=0)
    assert T == pytest.approx(np.eye(4), abs=1e-6)


def test_sift_without_texture_fails():
    view = sphere_view()
    view.image = np.full_like(view.image, 128)
    with pytest.raises(MethodFailure):
        sift_ransac(view, view, size=1.0, seed=0)


def test_icp_from_identity_on_identical_views():
    run = run_method(METHODS["icp"], context())
    assert run.T_1_from_0 == pytest.approx(np.eye(4), abs=1e-6)
