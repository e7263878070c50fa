"""Flow and pose error measures (per sample, under no_grad by the callers), and the numpy
entry points `eval` uses: one pair's pose and flow errors, recall and step-size bins.

Pose errors are for T_1_from_0 (V1 = R V0 + t). AE follows the paper: the mean distance
of R V0 + t to the corresponding view-1 point over the valid ground-truth correspondences;
with exact ground truth that point is R_gt V0 + t_gt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from scanalign.geometry.torch_ops import rotation_angle


def _masked_mean(values: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """values, valid: (B, H, W) -> (B,) mean over valid pixels (NaN where none)."""
    count = valid.sum((1, 2))
    return (values * valid).sum((1, 2)) / count.where(count > 0, torch.nan)


def endpoint_error(flow: torch.Tensor, flow_gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean EPE per sample. flow, flow_gt: (B, 2, H, W) px; valid: (B, 1, H, W) -> (B,)."""
    epe = (flow - flow_gt).norm(dim=1)
    return _masked_mean(epe, valid[:, 0].float())


def flow_outliers(flow: torch.Tensor, flow_gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Fl: fraction of valid pixels with EPE > 3 px and > 5 % of the true flow; (B,)."""
    epe = (flow - flow_gt).norm(dim=1)
    bad = (epe > 3.0) & (epe > 0.05 * flow_gt.norm(dim=1))
    return _masked_mean(bad.float(), valid[:, 0].float())


def alignment_error(R: torch.Tensor, t: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor,
                    vertices0: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """AE per sample. R, R_gt: (B, 3, 3); t, t_gt: (B, 3); vertices0: (B, 3, H, W);
    valid: (B, 1, H, W) pixels with a correspondence. -> (B,) in the units of vertices0."""
    v = vertices0.flatten(2)
    moved = R @ v + t[..., None]
    target = R_gt @ v + t_gt[..., None]
    dist = (moved - target).norm(dim=1).view_as(valid[:, 0])
    return _masked_mean(dist, valid[:, 0].float())


def rotation_error_deg(R: torch.Tensor, R_gt: torch.Tensor) -> torch.Tensor:
    """RRE: angle of R^T R_gt in degrees; (B, 3, 3) -> (B,)."""
    return torch.rad2deg(rotation_angle(R.transpose(1, 2) @ R_gt))


def translation_error(t: torch.Tensor, t_gt: torch.Tensor) -> torch.Tensor:
    """||t - t_gt||; (B, 3) -> (B,)."""
    return (t - t_gt).norm(dim=1)


# ---- numpy entry points for `eval` (one pair at a time) ---------------------------------

RECALL_LEVELS_DEG = (2.0, 5.0, 15.0)
"""recall_2 needs RRE < 2 deg and AE < STRICT_AE_PCT; recall_5 / recall_15 RRE alone."""
STRICT_AE_PCT = 1.0
STEP_BINS_DEG = (15, 30, 45, 60, 90)
STEP_BIN_EDGES_DEG = (22.5, 37.5, 52.5, 75.0)
"""A pair's true rotation goes to the nearest bin: 0-22.5 -> 15, 22.5-37.5 -> 30,
37.5-52.5 -> 45, 52.5-75 -> 60, above 75 -> 90 (75 is the 60/90 midpoint)."""


@dataclass(frozen=True)
class PoseErrors:
    """Errors of one estimated T_1_from_0 against the ground truth.

    rre_deg: rotation error (degrees); te: ||t - t_gt|| (scene units) and te_pct (% of
    the object size); ae: alignment error (scene units) over the view-0 points;
    ae_cube: the same in the unit-cube space of the network (the paper's AE);
    ae_pct: % of the object size. All infinite for a failed method.
    """

    rre_deg: float
    te: float
    te_pct: float
    ae: float
    ae_cube: float
    ae_pct: float

    @property
    def failed(self) -> bool:
        return not np.isfinite(self.rre_deg)


FAILED = PoseErrors(*(6 * [math.inf]))


def pose_errors(T_est: np.ndarray, T_gt: np.ndarray, points0: np.ndarray, size: float,
                cube_scale: float) -> PoseErrors:
    """PoseErrors of T_est (4, 4) vs T_gt (4, 4); points0: (N, 3) view-0 points with a
    correspondence (scene units); size: the object size (scene units); cube_scale: the
    unit-cube scale s of the pair (X_cube = s (X - mu)), so AE_cube = s AE (same points)."""
    if np.shape(T_est) != (4, 4) or np.shape(T_gt) != (4, 4):
        raise ValueError(f"poses must be (4, 4), got {np.shape(T_est)} and {np.shape(T_gt)}")
    if np.ndim(points0) != 2 or np.shape(points0)[1] != 3 or len(points0) == 0:
        raise ValueError(f"points0 must be (N, 3) with N > 0, got {np.shape(points0)}")
    T, T_gt_ = (torch.as_tensor(np.asarray(x, np.float64))[None] for x in (T_est, T_gt))
    vertices = torch.as_tensor(np.asarray(points0, np.float64)).T[None, :, :, None]
    valid = torch.ones(1, 1, vertices.shape[2], 1, dtype=torch.float64)
    ae = float(alignment_error(T[:, :3, :3], T[:, :3, 3], T_gt_[:, :3, :3], T_gt_[:, :3, 3],
                               vertices, valid)[0])
    te = float(translation_error(T[:, :3, 3], T_gt_[:, :3, 3])[0])
    rre = float(rotation_error_deg(T[:, :3, :3], T_gt_[:, :3, :3])[0])
    return PoseErrors(rre, te, 100.0 * te / size, ae, cube_scale * ae, 100.0 * ae / size)


def recall_pct(errors: list[PoseErrors], max_rre_deg: float,
               max_ae_pct: float | None = None) -> float:
    """% of the pairs with RRE < max_rre_deg (and AE < max_ae_pct % of size if given);
    failures count as misses. 0 for no pairs."""
    if not errors:
        return 0.0
    hits = [e.rre_deg < max_rre_deg and (max_ae_pct is None or e.ae_pct < max_ae_pct)
            for e in errors]
    return 100.0 * float(np.mean(hits))


def recall_curve(rre_deg: np.ndarray, thresholds_deg: np.ndarray) -> np.ndarray:
    """% of (N,) rotation errors below each of (T,) thresholds -> (T,)."""
    rre = np.asarray(rre_deg, np.float64)
    if rre.size == 0:
        return np.zeros(len(thresholds_deg))
    return 100.0 * (rre[None, :] < np.asarray(thresholds_deg)[:, None]).mean(axis=1)


def step_bin(angle_deg: float) -> int:
    """The STEP_BINS_DEG entry nearest to a true rotation angle (degrees)."""
    return STEP_BINS_DEG[int(np.searchsorted(STEP_BIN_EDGES_DEG, angle_deg, side="right"))]


@dataclass(frozen=True)
class FlowErrors:
    """Flow errors of one pair (pixels of the images compared).

    epe_visible: mean EPE on the sparse ground truth (points seen in both views);
    epe_occluded: on the pixels only the dense ground truth has (occluded in view 1),
    None without dense flow or occluded pixels; fl_visible / fl_occluded: % of those
    pixels with EPE > 3 px and > 5 % of the true flow.
    """

    epe_visible: float | None
    epe_occluded: float | None
    fl_visible: float | None
    fl_occluded: float | None


def flow_errors(flow: np.ndarray, sparse_flow: np.ndarray, sparse_valid: np.ndarray,
                dense_flow: np.ndarray | None = None,
                dense_valid: np.ndarray | None = None) -> FlowErrors:
    """FlowErrors of a predicted F01 (H, W, 2) px against the sparse ground truth
    (H, W, 2) with validity (H, W) and optionally the dense one (same shapes)."""
    epe_vis, fl_vis = _flow_pair(flow, sparse_flow, sparse_valid)
    epe_occ = fl_occ = None
    if dense_flow is not None and dense_valid is not None:
        epe_occ, fl_occ = _flow_pair(flow, dense_flow, dense_valid & ~sparse_valid)
    return FlowErrors(epe_vis, epe_occ, fl_vis, fl_occ)


def _flow_pair(flow: np.ndarray, flow_gt: np.ndarray, valid: np.ndarray):
    """(mean EPE, Fl in %) over `valid`, or (None, None) without valid pixels."""
    if not valid.any():
        return None, None
    f, g = (torch.as_tensor(np.asarray(x, np.float64)).permute(2, 0, 1)[None] for x in (flow, flow_gt))
    v = torch.as_tensor(valid)[None, None]
    return float(endpoint_error(f, g, v)[0]), 100.0 * float(flow_outliers(f, g, v)[0])
