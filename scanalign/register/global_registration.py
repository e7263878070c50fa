"""Global registration without a start pose: FPFH features (Open3D) + RANSAC.

The RANSAC is our own, in numpy with a seeded generator: Open3D's returns a different
pose from run to run even after `o3d.utility.random.seed` (its sampling is shared
between threads), and a pipeline whose result changes between runs cannot be tested
or trusted. It follows Open3D's recipe: mutual nearest neighbours in feature space,
triplets checked for edge-length similarity and for all three points landing within
the inlier distance, the best triplet by inlier count, then a least-squares fit on
its inliers.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from scanalign.geometry.transforms import make_transform
from scanalign.register.cloud import ScanCloud
from scanalign.register.options import GlobalOptions

_BATCH = 1000
_MIN_MUTUAL = 30


def fpfh_ransac(source: ScanCloud, target: ScanCloud, options: GlobalOptions) -> np.ndarray:
    """A coarse T_1_from_0 (4, 4) from FPFH matches; identity if no triplet passes.
    Deterministic for a given seed."""
    voxel = options.voxel * max(source.size, target.size)
    radius = options.feature_radius * voxel
    src_cloud, src_fpfh = source.features(voxel, radius, options.feature_max_nn)
    tgt_cloud, tgt_fpfh = target.features(voxel, radius, options.feature_max_nn)
    src = np.asarray(src_cloud.points)
    tgt = np.asarray(tgt_cloud.points)
    i_src, i_tgt = feature_matches(np.asarray(src_fpfh.data).T, np.asarray(tgt_fpfh.data).T)
    return ransac(src[i_src], tgt[i_tgt], options.distance * voxel, options)


def feature_matches(src_features: np.ndarray, tgt_features: np.ndarray):
    """Indices (i_src, i_tgt) of mutual nearest neighbours between (N, D) and (M, D)
    features; all source -> target matches if fewer than _MIN_MUTUAL are mutual."""
    forward = cKDTree(tgt_features).query(src_features)[1]
    backward = cKDTree(src_features).query(tgt_features)[1]
    i_src = np.arange(len(src_features))
    mutual = backward[forward] == i_src
    if mutual.sum() >= _MIN_MUTUAL:
        return i_src[mutual], forward[mutual]
    return i_src, forward


def ransac(src: np.ndarray, tgt: np.ndarray, distance: float,
           options: GlobalOptions) -> np.ndarray:
    """T_tgt_from_src (4, 4) from (N, 3) putative correspondences src[i] <-> tgt[i]."""
    if len(src) < 3:
        return np.eye(4)
    rng = np.random.default_rng(options.seed)
    best_count, best_T = 0, np.eye(4)
    done, needed = 0, options.max_iterations
    while done < min(needed, options.max_iterations):
        triplets = rng.integers(0, len(src), size=(_BATCH, 3))
        done += _BATCH
        R, t = _checked_kabsch(src[triplets], tgt[triplets], distance, options.edge_length)
        if len(R) == 0:
            continue
        counts = _inlier_counts(src, tgt, R, t, distance)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best_T = int(counts[k]), make_transform(R[k], t[k])
            needed = _iterations_needed(best_count / len(src), options.confidence)
    return _refit(src, tgt, best_T, distance) if best_count >= 3 else best_T


def _checked_kabsch(src3: np.ndarray, tgt3: np.ndarray, distance: float, similarity: float):
    """Rotations (K, 3, 3) and translations (K, 3) of the (B, 3, 3) triplets that pass
    the edge-length and the distance checkers."""
    edges = [(0, 1), (1, 2), (2, 0)]
    len_src = np.stack([np.linalg.norm(src3[:, a] - src3[:, b], axis=1) for a, b in edges], 1)
    len_tgt = np.stack([np.linalg.norm(tgt3[:, a] - tgt3[:, b], axis=1) for a, b in edges], 1)
    ok = np.all((len_src > similarity * len_tgt) & (len_tgt > similarity * len_src), axis=1)
    ok &= np.all(len_src > 1e-9, axis=1)
    R, t = kabsch(src3[ok], tgt3[ok])
    moved = np.einsum("kij,knj->kni", R, src3[ok]) + t[:, None]
    close = np.all(np.linalg.norm(moved - tgt3[ok], axis=2) < distance, axis=1)
    return R[close], t[close]


def kabsch(src: np.ndarray, tgt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid fits of (K, N, 3) point sets: R (K, 3, 3), t (K, 3), tgt = R src + t."""
    c_src, c_tgt = src.mean(axis=1), tgt.mean(axis=1)
    H = np.einsum("kni,knj->kij", src - c_src[:, None], tgt - c_tgt[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("kji,klj->kil", Vt, U)))
    D = np.zeros_like(H)
    D[:, 0, 0], D[:, 1, 1], D[:, 2, 2] = 1.0, 1.0, d
    R = np.einsum("kji,kjl,kml->kim", Vt, D, U)
    return R, c_tgt - np.einsum("kij,kj->ki", R, c_src)


def _inlier_counts(src, tgt, R, t, distance) -> np.ndarray:
    """(K,) number of correspondences within `distance` under each of K poses."""
    moved = np.einsum("kij,nj->kni", R, src) + t[:, None]
    return np.sum(np.sum((moved - tgt[None]) ** 2, axis=2) < distance**2, axis=1)


def _iterations_needed(inlier_ratio: float, confidence: float) -> int:
    """RANSAC's bound: iterations to draw one all-inlier triplet with `confidence`."""
    p_good = inlier_ratio**3
    if p_good >= 1.0:
        return 0
    return int(np.ceil(np.log(1.0 - confidence) / np.log(1.0 - p_good)))


def _refit(src, tgt, T, distance) -> np.ndarray:
    """Least-squares fit on the inliers of T."""
    moved = src @ T[:3, :3].T + T[:3, 3]
    inliers = np.linalg.norm(moved - tgt, axis=1) < distance
    R, t = kabsch(src[inliers][None], tgt[inliers][None])
    return make_transform(R[0], t[0])
