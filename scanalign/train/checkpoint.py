"""Atomic, pickle-free training checkpoints.

One file holds everything a resume needs (model, optimizer, scheduler, RNG, step), so a
kill can never leave weights and optimizer state from different steps. It contains only
tensors, numbers and strings and is loaded with `torch.load(weights_only=True)`.
"""

from __future__ import annotations

from pathlib import Path

import torch

from scanalign.errors import InputError
from scanalign.io.atomic import atomic_path

CHECKPOINT_FILE = "last.pt"


def save_checkpoint(folder: Path, model, optimizer, scheduler, step: int,
                    extra: dict[str, float] | None = None) -> Path:
    path = Path(folder) / CHECKPOINT_FILE
    state = {
        **(extra or {}),
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "step": step,
    }
    with atomic_path(path) as tmp:
        torch.save(state, tmp)
    return path


def load_checkpoint(folder: Path) -> dict:
    path = Path(folder) / CHECKPOINT_FILE
    if not path.is_file():
        raise InputError(f"{path}: no checkpoint to resume from (start without --resume)")
    try:
        return torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # torch raises many kinds for a damaged file
        raise InputError(f"{path}: not a readable checkpoint ({err.__class__.__name__})") from None
