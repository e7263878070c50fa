"""Registration the same from run to run: Open3D on one thread, the pairs spread over
threads of our own.

Open3D's multi-threaded reductions (ICP's normal equations, its fitness and RMSE) add
the threads' partial sums in an order that changes between runs: one ICP call from the
same start on the same clouds ends about 1e-13 apart from run to run, and where ICP
slides far from a wrong start, or a verdict's figure lies at its threshold, that grows
into another result (on the benchmark, five of 240 pairs and one sequence's choice of
start differed between two runs of the same code). On one thread Open3D gives the same
result every run. Open3D releases the GIL while it works, so the pairs, independent of
one another, run on PAIR_WORKERS Python threads instead, which costs about what
Open3D's own threads saved (one ICP call: 150 ms on one thread, 100 ms on Open3D's two,
94 ms a call with two calls at a time on 2 cores). The joint refinement, which visits
the views in turn, and the loop edge run on one thread.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import TypeVar

import open3d as o3d

PAIR_WORKERS = os.cpu_count() or 1
"""Pairs registered at a time by default: one per core, as Open3D's own threads were.
The result does not depend on it."""

Item = TypeVar("Item")
Result = TypeVar("Result")


@contextmanager
def deterministic_open3d() -> Iterator[None]:
    """Open3D on one thread inside the block; after it, a limit of the count it had
    (Open3D's limit is process-wide: two blocks on different threads would undo each
    other's, so registration runs one sequence at a time)."""
    before = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(before)


def map_in_threads(function: Callable[[Item], Result], items: Iterable[Item],
                   workers: int = PAIR_WORKERS) -> Iterator[Result]:
    """function(item) for every item, `workers` at a time on threads, yielded in the
    items' order (so progress can be reported as the results come); an exception in
    one is raised when its turn comes. The calls may share inputs only to read them,
    or to fill caches that every call fills with the same value (ScanCloud's levels).
    Items not started yet are cancelled when the caller stops early."""
    todo: Sequence[Item] = list(items)
    if workers < 2 or len(todo) < 2:
        yield from map(function, todo)
        return
    pool = ThreadPoolExecutor(min(workers, len(todo)))
    try:
        yield from pool.map(function, todo)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
