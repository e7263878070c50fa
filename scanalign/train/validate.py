"""Validation on the test split (unseen objects): flow EPE and pose errors per method."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch.utils.data import DataLoader

from scanalign.evaluate.metrics import (
    alignment_error,
    endpoint_error,
    rotation_error_deg,
    translation_error,
)
from scanalign.net.flow2pose import POSE_OUTPUTS
from scanalign.net.losses import LossTarget
from scanalign.train.data import network_inputs


def loss_target(batch: dict[str, torch.Tensor]) -> LossTarget:
    """The ground truth of a training batch (keys of `train.data.pair_to_sample`)."""
    return LossTarget(flow=batch["flow01"], flow_mask=batch["valid01"],
                      vertices0=batch["vertices0"], vertices1=batch["vertices1"],
                      mask1=batch["mask1"], R=batch["R_gt"], t=batch["t_gt"])


@torch.no_grad()
def validate(model, dataset, batch_size: int, device: torch.device,
             progress: Callable[[int, int], None] | None = None) -> dict[str, float]:
    """Means over the dataset: epe, and ae_/rot_/trans_ for each pose method.
    progress(done, total) is called with the samples done after each batch."""
    model.eval()
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    report = progress or (lambda done, total: None)
    done = 0
    for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False):
        batch = {key: value.to(device) for key, value in batch.items()}
        # backward_flow: Procrustes weighted as `align` weights it (forward-backward check).
        out = model(**network_inputs(batch, device), backward_flow=True)
        per_sample = {"epe": endpoint_error(out.flow, batch["flow01"], batch["valid01"])}
        for name, attr in POSE_OUTPUTS.items():
            pose = getattr(out, attr)
            per_sample[f"ae_{name}"] = alignment_error(pose.R, pose.t, batch["R_gt"], batch["t_gt"],
                                                       batch["vertices0"], batch["valid01"])
            per_sample[f"rot_{name}"] = rotation_error_deg(pose.R, batch["R_gt"])
            per_sample[f"trans_{name}"] = translation_error(pose.t, batch["t_gt"])
        for key, values in per_sample.items():
            # A sample without a valid correspondence has no error (NaN): left out, not 0.
            finite = values[torch.isfinite(values)]
            sums[key] = sums.get(key, 0.0) + float(finite.sum())
            counts[key] = counts.get(key, 0) + finite.numel()
        done += len(per_sample["epe"])
        report(done, len(dataset))
    return {key: round(value / max(counts[key], 1), 5) for key, value in sums.items()}
