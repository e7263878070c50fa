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


CHECKPOINT_KEYS = {"model": dict, "optimizer": dict, "scheduler": dict, "torch_rng": torch.Tensor,
                   "step": int}
"""The parts a resume needs, and the type each must have."""


def require_checkpoint(folder: Path) -> Path:
    """The checkpoint's path, or InputError: the folder holds none."""
    path = Path(folder) / CHECKPOINT_FILE
    if not path.is_file():
        raise InputError(f"{path}: no checkpoint to resume from (start without --resume)")
    return path


def load_checkpoint(folder: Path) -> dict:
    """The state `save_checkpoint` wrote; InputError naming the file when it is missing,
    unreadable, or lacks a part a resume needs."""
    path = require_checkpoint(folder)
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # torch raises many kinds for a damaged file
        raise InputError(f"{path}: not a readable checkpoint ({err.__class__.__name__})") from None
    if not isinstance(state, dict):
        raise InputError(f"{path}: not a checkpoint of scanalign train")
    for key, kind in CHECKPOINT_KEYS.items():
        if not isinstance(state.get(key), kind):
            raise InputError(f"{path}: not a whole checkpoint (its {key} is missing or damaged)")
    return state
