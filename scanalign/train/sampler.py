"""Batches as a pure function of the step, so a resumed run sees the same data order."""

from __future__ import annotations

import torch
from torch.utils.data import Sampler


def epoch_permutation(size: int, seed: int, epoch: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed * 100_003 + epoch)
    return torch.randperm(size, generator=generator)


def batch_indices(step: int, size: int, global_batch: int, seed: int, rank: int = 0,
                  world_size: int = 1) -> list[int]:
    """Sample indices of this rank at `step`: positions [step*B, (step+1)*B) of the
    endless chain of seeded per-epoch permutations, every world_size-th from rank."""
    positions = range(step * global_batch + rank, (step + 1) * global_batch, world_size)
    out, cached_epoch, perm = [], -1, None
    for pos in positions:
        epoch, offset = divmod(pos, size)
        if epoch != cached_epoch:
            perm, cached_epoch = epoch_permutation(size, seed, epoch), epoch
        out.append(int(perm[offset]))
    return out


class StepBatchSampler(Sampler[list[int]]):
    """Yields the batches of steps start_step .. total_steps - 1."""

    def __init__(self, size: int, global_batch: int, seed: int, start_step: int, total_steps: int,
                 rank: int = 0, world_size: int = 1):
        self.args = (size, global_batch, seed, rank, world_size)
        self.start_step, self.total_steps = start_step, total_steps

    def __len__(self) -> int:
        return max(self.total_steps - self.start_step, 0)

    def __iter__(self):
        size, batch, seed, rank, world = self.args
        for step in range(self.start_step, self.total_steps):
            yield batch_indices(step, size, batch, seed, rank, world)
