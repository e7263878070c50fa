"""Batches as a pure function of the step, so a resumed run sees the same data order."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch.utils.data import Sampler


def batch_indices(step: int, pool: int, global_batch: int, seed: int, rank: int = 0,
                  world_size: int = 1) -> list[int]:
    """Positions in [0, pool) of this rank's samples at `step`.

    The global batch (distinct positions while the pool holds enough) is drawn with a
    generator seeded by (seed, step) alone, so any step can be reproduced without
    replaying the ones before it; rank takes every world_size-th of it.
    """
    # manual_seed takes 64 bits and wraps negative numbers the same way: a --seed beyond
    # them wraps too instead of overflowing, and every other seed draws as before.
    generator = torch.Generator().manual_seed((seed * 1_000_003 + step) % 2**64)
    if pool >= global_batch:
        drawn = torch.randperm(pool, generator=generator)[:global_batch]
    else:
        drawn = torch.randint(pool, (global_batch,), generator=generator)
    return [int(i) for i in drawn[rank::world_size]]


class StepBatchSampler(Sampler[list[int]]):
    """Yields the batches of steps start_step .. total_steps - 1.

    order: the dataset's sample indices, easiest first; pool(step): how many of the
    first of them step may draw from (a curriculum widens it; len(order) for none).
    """

    def __init__(self, order: Sequence[int], pool: Callable[[int], int], global_batch: int,
                 seed: int, start_step: int, total_steps: int, rank: int = 0,
                 world_size: int = 1):
        self.order, self.pool = list(order), pool
        self.args = (global_batch, seed, rank, world_size)
        self.start_step, self.total_steps = start_step, total_steps

    def __len__(self) -> int:
        return max(self.total_steps - self.start_step, 0)

    def __iter__(self):
        batch, seed, rank, world = self.args
        for step in range(self.start_step, self.total_steps):
            positions = batch_indices(step, self.pool(step), batch, seed, rank, world)
            yield [self.order[p] for p in positions]
