"""Summaries of evaluated pairs: per method and for the flow, over groups of pairs (all, per
light mode, per step-size bin, per light mode and step bin)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from scanalign.evaluate.metrics import RECALL_LEVELS_DEG, STEP_BINS_DEG, STRICT_AE_PCT, recall_pct

if TYPE_CHECKING:
    from scanalign.evaluate.pairs import PairRecord

ALL = "all"


@dataclass(frozen=True)
class MethodSummary:
    """One method over a group of pairs.

    recall_2: % of pairs with RRE < 2 deg and AE < 1 % of the size; recall_5, recall_15:
    % with RRE below 5 / 15 deg; medians count failures as infinite (None if more than
    half failed); ae_cube_mean: the paper's mean AE (unit cube) over the pairs the method
    did not fail on (None if it failed on all); seconds_mean: time per pair.
    """

    method: str
    pairs: int
    failures: int
    recall_2: float
    recall_5: float
    recall_15: float
    rre_median_deg: float | None
    ae_cube_mean: float | None
    ae_cube_median: float | None
    ae_pct_median: float | None
    te_pct_median: float | None
    seconds_mean: float


@dataclass(frozen=True)
class FlowSummary:
    """Means of the network's flow errors over the pairs that have them (px, % for Fl)."""

    pairs: int
    epe_visible: float | None
    epe_occluded: float | None
    fl_visible: float | None
    fl_occluded: float | None


@dataclass(frozen=True)
class GroupSummary:
    """A group of pairs: light 'all' or a light mode, step_bin None (all) or a bin (deg)."""

    light: str
    step_bin: int | None
    pairs: int
    flow: FlowSummary | None
    methods: tuple[MethodSummary, ...]

    def method(self, name: str) -> MethodSummary | None:
        return next((m for m in self.methods if m.method == name), None)


def summarise(records: Sequence[PairRecord], methods: Sequence[str]) -> tuple[GroupSummary, ...]:
    """Groups in table order: all pairs, each light mode, each step bin (all lights), each
    (light mode, step bin); only groups that hold pairs."""
    lights = sorted({r.light for r in records})
    keys = [(ALL, None)] + [(light, None) for light in lights]
    keys += [(light, b) for light in [ALL, *lights] for b in STEP_BINS_DEG]
    groups = []
    for light, bin_deg in keys:
        members = [r for r in records if light in (ALL, r.light) and bin_deg in (None, r.step_bin)]
        if members:
            groups.append(GroupSummary(light, bin_deg, len(members), _flow(members),
                                       tuple(_method(members, name) for name in methods)))
    return tuple(groups)


def _method(records: Sequence[PairRecord], name: str) -> MethodSummary:
    outcomes = [o for r in records for o in r.outcomes if o.method == name]
    errors = [o.errors for o in outcomes]
    ok = [e for e in errors if not e.failed]
    strict, loose, coarse = RECALL_LEVELS_DEG
    return MethodSummary(
        method=name, pairs=len(outcomes), failures=len(errors) - len(ok),
        recall_2=recall_pct(errors, strict, STRICT_AE_PCT), recall_5=recall_pct(errors, loose),
        recall_15=recall_pct(errors, coarse),
        rre_median_deg=_median([e.rre_deg for e in errors]),
        ae_cube_mean=float(np.mean([e.ae_cube for e in ok])) if ok else None,
        ae_cube_median=_median([e.ae_cube for e in errors]),
        ae_pct_median=_median([e.ae_pct for e in errors]),
        te_pct_median=_median([e.te_pct for e in errors]),
        seconds_mean=float(np.mean([o.seconds for o in outcomes])))


def _median(values: list[float]) -> float | None:
    """Median with failures as +inf; None when it is infinite (or no values)."""
    if not values:
        return None
    median = float(np.median(values))
    return median if np.isfinite(median) else None


def _flow(records: Sequence[PairRecord]) -> FlowSummary | None:
    flows = [r.flow for r in records if r.flow is not None]
    if not flows:
        return None

    def mean(key: str) -> float | None:
        values = [getattr(f, key) for f in flows if getattr(f, key) is not None]
        return float(np.mean(values)) if values else None

    return FlowSummary(len(flows), mean("epe_visible"), mean("epe_occluded"),
                       mean("fl_visible"), mean("fl_occluded"))
