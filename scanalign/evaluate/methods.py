"""The pose methods `eval` compares on the same pairs, each giving T_1_from_0 (V1 = R V0 + t).

- net-1step, net-3step, net-procrustes: Flow2PoseNet's poses, mapped to raw coordinates
  (register.network); net-refined: the procrustes pose re-estimated on view 1
  reprojected at it (reproject.py); each also `+icp`: coarse-to-fine point-to-plane
  ICP from it.
- net-3step-flipavg, net-procrustes-flipavg: those poses averaged over the pair's four
  image flips (net.flips), one pass of four times the batch; not `align`'s: on the
  benchmark's sensor sets it aligned fewer views with them.
- scanalign: what `align` does for each pair (register.register_pair): ICP from the
  network's procrustes pose, then while each fails its verdict from its 3step pose,
  FPFH + RANSAC, and the refined pose.
- fpfh-ransac+icp: FPFH features + seeded RANSAC (register.global_registration), then ICP:
  the classical global registration, with the same ICP as scanalign's.
- icp: ICP from the identity.
- sift-ransac (+icp): SIFT on the gray images (ratio test), matches lifted to 3D with the
  vertex maps, a rigid pose by seeded 3-point RANSAC: the brightness-based method the
  paper argues against.

What several methods share on a pair (the network's forward pass, the registration
clouds) is computed once per pair, and its time is charged to every method using it,
so each method's time is what it would cost alone.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from scanalign.io.paths import readable
from scanalign.net.flips import ALL_FLIPS, NO_FLIPS, Flip
from scanalign.register import (
    GlobalOptions,
    IcpOptions,
    RegisterOptions,
    ScanCloud,
    fpfh_ransac,
    object_size,
    register_pair,
)
from scanalign.register.global_registration import ransac
from scanalign.register.icp import refine_icp
from scanalign.register.network import (
    REFINED,
    NetworkEstimate,
    NetworkPoseEstimator,
)
from scanalign.scan import View

NETWORK_POSES = ("1step", "3step", "procrustes", REFINED)
FLIP_AVERAGED_POSES = ("3step", "procrustes")
FLIP_AVERAGED_SUFFIX = "-flipavg"
SIFT_RATIO = 0.8
MIN_SIFT_MATCHES = 6
MIN_RANSAC_INLIERS = 4


def load_network(weights: Path | None, refine: bool = True) -> tuple[NetworkPoseEstimator, Path]:
    """(the network, its weights file): `weights`, else $SCANALIGN_WEIGHTS, else the
    shipped weights; InputError as `require_weights` where that file is not there.
    refine: the refined pose's weights are loaded too."""
    estimator = NetworkPoseEstimator(weights, refine=refine)
    return estimator, readable(estimator.path)


class MethodFailure(Exception):
    """A method found no pose on a pair (too few matches, no consensus)."""


class PairContext:
    """One pair and what the methods share, each computed once.

    view0, view1: the pair; estimator: the network or None; seed: of every RANSAC;
    size: the object size (the larger of the views' bounding-box diagonals, scene units),
    as `register_pair` uses it.
    """

    def __init__(self, view0: View, view1: View, estimator: NetworkPoseEstimator | None,
                 seed: int):
        self.view0, self.view1, self.estimator, self.seed = view0, view1, estimator, seed
        self.size = max(object_size(view0.points()), object_size(view1.points()))
        self._values: dict[str, object] = {}
        self._costs: dict[str, float] = {}
        self._used: set[str] = set()
        self._computed = 0.0

    def shared(self, key: Hashable, compute: Callable[[], object]):
        """compute() once per pair (its exception too); the caller is charged its time."""
        if key not in self._values:
            start = time.perf_counter()
            try:
                self._values[key] = compute()
            except Exception as err:  # re-raised to every method that asks
                self._values[key] = err
            self._costs[key] = time.perf_counter() - start
            self._computed += self._costs[key]
        self._used.add(key)
        value = self._values[key]
        if isinstance(value, Exception):
            raise value
        return value

    def network(self, flips: tuple[Flip, ...] = NO_FLIPS) -> NetworkEstimate:
        """The network's estimate for the pair, its poses averaged over `flips`."""
        if self.estimator is None:
            raise MethodFailure("no network weights")
        estimate = self.shared(("network", flips),
                               lambda: self.estimator.estimate(self.view0, self.view1, flips))
        # The refined pose is shared too, so every method using it is charged its passes.
        return replace(estimate, refine=lambda T: self.shared(("refined", T.tobytes()),
                                                              lambda: estimate.refine(T)))

    def clouds(self) -> tuple[ScanCloud, ScanCloud]:
        return self.shared("clouds", lambda: (ScanCloud.from_view(self.view0, self.size),
                                              ScanCloud.from_view(self.view1, self.size)))

    def start_run(self) -> None:
        """Begin timing one method: forget the shared values the previous one used."""
        self._used, self._computed = set(), 0.0

    def charge(self, elapsed: float) -> float:
        """A method's seconds: `elapsed` less the shared work computed during it, plus the
        cost of every shared value it used."""
        return elapsed - self._computed + sum(self._costs[key] for key in self._used)


@dataclass(frozen=True)
class Method:
    """name: as in --methods; estimate(context) -> T_1_from_0 (4, 4), raising on failure;
    needs_network: it uses Flow2PoseNet; needs_refinement: the refined pose too (its
    passes may run on weights of their own)."""

    name: str
    estimate: Callable[[PairContext], np.ndarray]
    needs_network: bool = False
    needs_refinement: bool = False


@dataclass(frozen=True)
class MethodRun:
    """One method on one pair: T_1_from_0 (4, 4) or None when it failed (error says why)."""

    T_1_from_0: np.ndarray | None
    seconds: float
    error: str | None = None


def run_method(method: Method, context: PairContext) -> MethodRun:
    """Run one method; any exception or a non-finite pose is a failure, never a crash."""
    context.start_run()
    start = time.perf_counter()
    try:
        T, error = np.asarray(method.estimate(context), dtype=np.float64), None
    except Exception as err:  # a failing method is a result, not a crash
        T, error = None, f"{type(err).__name__}: {err}"
    seconds = context.charge(time.perf_counter() - start)
    if T is not None and (T.shape != (4, 4) or not np.all(np.isfinite(T))):
        T, error = None, "non-finite pose"
    return MethodRun(T, seconds, error)


def _network_pose(name: str, flips: tuple[Flip, ...] = NO_FLIPS) -> Callable[[PairContext], np.ndarray]:
    return lambda context: context.network(flips).pose(name)


def _then_icp(start: Callable[[PairContext], np.ndarray]) -> Callable[[PairContext], np.ndarray]:
    def estimate(context: PairContext) -> np.ndarray:
        T_init = start(context)
        source, target = context.clouds()
        return refine_icp(source, target, T_init, IcpOptions()).T_1_from_0
    return estimate


def _scanalign(context: PairContext) -> np.ndarray:
    hypotheses = context.network().hypotheses()
    source, target = context.clouds()
    options = RegisterOptions(global_=GlobalOptions(seed=context.seed))
    return register_pair(source, target, hypotheses, options).T_1_from_0


def _fpfh(context: PairContext) -> np.ndarray:
    source, target = context.clouds()
    return fpfh_ransac(source, target, GlobalOptions(seed=context.seed))


def _identity(context: PairContext) -> np.ndarray:
    return np.eye(4)


def _sift(context: PairContext) -> np.ndarray:
    return sift_ransac(context.view0, context.view1, context.size, context.seed)


def sift_matches(view0: View, view1: View, ratio: float = SIFT_RATIO):
    """SIFT keypoints on the object (depth mask) of both gray images, Lowe's ratio test,
    kept where both keypoints (rounded to a pixel) have depth.

    Returns (points0 (N, 3), points1 (N, 3)) camera-frame points of the matches."""
    sift = cv2.SIFT_create()
    found = [sift.detectAndCompute(v.image, v.mask.astype(np.uint8) * 255) for v in (view0, view1)]
    (kp0, desc0), (kp1, desc1) = found
    if desc0 is None or desc1 is None or len(kp0) < 2 or len(kp1) < 2:
        raise MethodFailure("too few SIFT keypoints")
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(desc0, desc1, k=2)
    good = [m for m, n in (pair for pair in knn if len(pair) == 2) if m.distance < ratio * n.distance]
    pix0 = _pixels([kp0[m.queryIdx].pt for m in good], view0.shape)
    pix1 = _pixels([kp1[m.trainIdx].pt for m in good], view1.shape)
    keep = view0.mask[pix0[:, 1], pix0[:, 0]] & view1.mask[pix1[:, 1], pix1[:, 0]]
    v0, v1 = view0.vertices(), view1.vertices()
    return (v0[pix0[keep, 1], pix0[keep, 0]].astype(np.float64),
            v1[pix1[keep, 1], pix1[keep, 0]].astype(np.float64))


def _pixels(points: list[tuple[float, float]], shape: tuple[int, int]) -> np.ndarray:
    """(N, 2) int (x, y) of keypoint positions rounded to the nearest pixel, clipped."""
    xy = np.rint(np.asarray(points, np.float64).reshape(-1, 2)).astype(np.int64)
    return np.clip(xy, 0, [shape[1] - 1, shape[0] - 1])


def sift_ransac(view0: View, view1: View, size: float, seed: int) -> np.ndarray:
    """T_1_from_0 (4, 4) from SIFT matches by seeded 3-point RANSAC (Kabsch) with the
    inlier distance of FPFH + RANSAC (a fraction of the object size `size`)."""
    points0, points1 = sift_matches(view0, view1)
    if len(points0) < MIN_SIFT_MATCHES:
        raise MethodFailure(f"{len(points0)} SIFT matches with depth, {MIN_SIFT_MATCHES} needed")
    options = GlobalOptions(seed=seed)
    distance = options.distance * options.voxel * size
    T = ransac(points0, points1, distance, options)
    moved = points0 @ T[:3, :3].T + T[:3, 3]
    inliers = int(np.sum(np.linalg.norm(moved - points1, axis=1) < distance))
    if inliers < MIN_RANSAC_INLIERS:
        raise MethodFailure(f"no RANSAC consensus ({inliers} inliers of {len(points0)} matches)")
    return T


def _registry() -> dict[str, Method]:
    methods = [Method(f"net-{name}", _network_pose(name), True, name == REFINED) for name in NETWORK_POSES]
    methods += [Method(f"{m.name}+icp", _then_icp(m.estimate), True, m.needs_refinement)
                for m in list(methods)]
    methods += [Method(f"net-{name}{FLIP_AVERAGED_SUFFIX}", _network_pose(name, ALL_FLIPS), True)
                for name in FLIP_AVERAGED_POSES]
    methods.append(Method("scanalign", _scanalign, True, True))   # the refined pose, last
    methods += [Method("fpfh-ransac+icp", _then_icp(_fpfh)), Method("icp", _then_icp(_identity)),
                Method("sift-ransac", _sift), Method("sift-ransac+icp", _then_icp(_sift))]
    return {m.name: m for m in methods}


METHODS: dict[str, Method] = _registry()
METHOD_NAMES: tuple[str, ...] = tuple(METHODS)
