"""The issues' numeric targets checked against a benchmark's own figures: each target, the
figure measured and whether it is met, so that the benchmark says plainly what falls
short instead of leaving the comparison to the reader.

Issue 4 (network): on inconsistent-light pairs 30-60 degrees apart, the 3 Step AE (unit
cube, median) at most the paper's 0.035 and the better of 3 Step and Procrustes within
5 degrees on 90 % of pairs; with consistent light an AE at most the paper's 0.023; one
pair's inference under 0.5 s; each also for the poses averaged over the image flips.
Issue 5 (align): every view within 1 degree on 9 of 10
8 x 45 sequences and on 8 of 10 5 x 72 and 4 x 90 ones; the network's pose alone within
5 degrees on 90 % of the 45-degree steps (the refined pose); the fused cloud's median distance to the mesh
under 0.5 % of the size; against the classical pipeline on every step size as many
views within 1 degree, a lower median view error and less time; an 8-view sequence at
640x480 aligned end to end in under 10 s (reading the views and every stage of `align`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from scanalign.evaluate.methods import FLIP_AVERAGED_SUFFIX
from scanalign.evaluate.network_steps import WITHIN_DEG, NetworkStep, within_pct
from scanalign.evaluate.pairs import PairRecord
from scanalign.evaluate.report import (
    Table,
    all_views_within,
    by_turntable_step,
    turntable_step_deg,
    view_errors_deg,
)
from scanalign.evaluate.sequences import CLASSICAL, SequenceEvaluation, is_default_network
from scanalign.register.network import REFINED

PAPER_AE_INCONSISTENT = 0.035
PAPER_AE_CONSISTENT = 0.023
NETWORK_ANGLES_DEG = (30.0, 60.0)
MAX_INFERENCE_S = 0.5
WITHIN_PCT = 90.0
VIEW_WITHIN_DEG = 1.0
SEQUENCES_ALL_WITHIN = {45.0: 0.9, 72.0: 0.8, 90.0: 0.8}
"""Turntable step -> share of the sequences with every view within VIEW_WITHIN_DEG."""
NETWORK_STEP_DEG = 45.0
MESH_MEDIAN_PCT = 0.5
LARGE_VIEWS = 8
"""The large sets' sequences the time target is about: 8 views (45-degree steps)."""
LARGE_MAX_S = 10.0
"""Seconds to read and align one of them, at most."""


@dataclass(frozen=True)
class TargetCheck:
    """One target: the issue it belongs to, what it asks, the figure measured, met."""

    issue: int
    target: str
    measured: str
    met: bool


def benchmark_targets(records: Sequence[PairRecord], sequences: Sequence[SequenceEvaluation],
                      steps: Sequence[NetworkStep],
                      large_sequences: Sequence[SequenceEvaluation] = (),
                      large_size: str = "640x480") -> list[TargetCheck]:
    """Every target the given figures can decide (a part of the benchmark that was not
    run, e.g. no sequences, gives none of its targets); large_sequences: clean sequences
    rendered at `large_size` (WIDTHxHEIGHT)."""
    return [*network_targets(records), *align_targets(sequences, steps),
            *large_targets(large_sequences, large_size)]


def network_targets(records: Sequence[PairRecord]) -> list[TargetCheck]:
    """Issue 4's targets on the pair records: for the network's poses as `align` takes
    them (net-3step, net-procrustes) and, where measured, averaged over the image flips
    (the -flipavg methods)."""
    checks = []
    for suffix, label in (("", ""), (FLIP_AVERAGED_SUFFIX, ", flip-averaged")):
        checks += _network_checks(records, f"net-3step{suffix}", f"net-procrustes{suffix}", label)
    return checks


def _network_checks(records: Sequence[PairRecord], three_step: str, procrustes: str,
                    label: str) -> list[TargetCheck]:
    lo, hi = NETWORK_ANGLES_DEG
    mid = [r for r in records if r.light == "inconsistent" and lo <= r.angle_deg <= hi]
    consistent = [r for r in records if r.light == "consistent"]
    checks = []
    if mid and _has(mid, three_step):
        # A failed pair (infinite AE) counts as the worst, as in the tables.
        ae = float(np.median([_errors(r, three_step).ae_cube for r in mid]))
        checks.append(_at_most(4, f"3 Step AE (unit cube, median){label}, inconsistent light, "
                                  f"{lo:g}-{hi:g} deg pairs (n={len(mid)})", ae, PAPER_AE_INCONSISTENT, 4))
    if mid and _has(mid, three_step) and _has(mid, procrustes):
        hits = [min(_errors(r, three_step).rre_deg, _errors(r, procrustes).rre_deg) < WITHIN_DEG
                for r in mid]
        pct = 100.0 * float(np.mean(hits))
        checks.append(TargetCheck(4, f"better of 3 Step and Procrustes{label} within {WITHIN_DEG:g} "
                                     f"deg, same pairs, % (at least {WITHIN_PCT:g})",
                                  f"{pct:.1f}", pct >= WITHIN_PCT))
    if consistent and _has(consistent, three_step):
        ae = float(np.median([_errors(r, three_step).ae_cube for r in consistent]))
        checks.append(_at_most(4, f"3 Step AE (unit cube, median){label}, consistent light, all "
                                  f"steps (n={len(consistent)})", ae, PAPER_AE_CONSISTENT, 4))
    if _has(records, three_step):
        seconds = float(np.mean([_outcome(r, three_step).seconds for r in records]))
        checks.append(_at_most(4, f"inference of one pair (network pass{label}, s)", seconds,
                               MAX_INFERENCE_S, 3, strict=True))
    return checks


def align_targets(sequences: Sequence[SequenceEvaluation],
                  steps: Sequence[NetworkStep]) -> list[TargetCheck]:
    """Issue 5's targets on the benchmark's turntable sequences."""
    checks = []
    network = by_turntable_step([e for e in sequences if is_default_network(e.estimator)])
    classical = by_turntable_step([e for e in sequences if e.estimator == CLASSICAL])
    for step, group in sorted(network.items()):
        share = SEQUENCES_ALL_WITHIN.get(step)
        if share is None:
            continue
        done = sum(all_views_within(e, VIEW_WITHIN_DEG) for e in group)
        need = int(np.ceil(share * len(group) - 1e-9))  # 0.9 x 10 is 9, whatever the float
        checks.append(TargetCheck(5, f"{group[0].n_views} x {step:g} deg: sequences with every view "
                                     f"within {VIEW_WITHIN_DEG:g} deg (at least {need})",
                                  f"{done}/{len(group)}", done >= need))
    on_step = [s for s in steps if turntable_step_deg(s.n_views) == NETWORK_STEP_DEG]
    if on_step:
        # One pose fixed in advance (the best the network gives alone, what `align --pose
        # refined` starts ICP from), not the best per pair picked with the ground truth.
        pct = within_pct(on_step, (REFINED,))
        checks.append(TargetCheck(5, f"network alone (refined pose) within {WITHIN_DEG:g} deg on "
                                     f"{NETWORK_STEP_DEG:g}-deg steps, % (at least {WITHIN_PCT:g})",
                                  f"{pct:.1f}", pct >= WITHIN_PCT))
    aligned = [e for group in network.values() for e in group
               if len(e.aligned_views) == e.n_views and e.surface is not None]
    if aligned:
        worst = max(e.surface.median_pct for e in aligned)
        checks.append(_at_most(5, f"cloud-to-mesh median, worst of the {len(aligned)} fully aligned "
                                  "sequences (% of size)", worst, MESH_MEDIAN_PCT, 3, strict=True))
    for step in sorted(set(network) & set(classical)):
        checks += _against_classical(step, network[step], classical[step])
    return checks


def large_targets(sequences: Sequence[SequenceEvaluation], size: str) -> list[TargetCheck]:
    """Issue 5's time target on the network's 8-view sequences at the large size: the
    slowest, reading the views and aligning them; and that each was aligned (every view
    within 1 degree), since a fast failure is no answer."""
    ours = [e for e in sequences if is_default_network(e.estimator) and e.n_views == LARGE_VIEWS]
    if not ours:
        return []
    # A time not measured counts as too slow, so that it cannot hide behind the others.
    slowest = max(e.seconds_with_reading if math.isfinite(e.seconds_with_reading) else math.inf
                  for e in ours)
    done = sum(all_views_within(e, VIEW_WITHIN_DEG) for e in ours)
    label = f"{LARGE_VIEWS} x {turntable_step_deg(LARGE_VIEWS):g} deg at {size}"
    return [
        _at_most(5, f"{label}: slowest of {len(ours)} sequences, reading and aligning, s",
                 slowest, LARGE_MAX_S, 1, strict=True),
        TargetCheck(5, f"{label}: sequences with every view within {VIEW_WITHIN_DEG:g} deg "
                       f"(all {len(ours)})", f"{done}/{len(ours)}", done == len(ours)),
    ]


def _against_classical(step: float, ours: list[SequenceEvaluation],
                       theirs: list[SequenceEvaluation]) -> list[TargetCheck]:
    a, b = view_errors_deg(ours), view_errors_deg(theirs)
    within_a, within_b = sum(a < VIEW_WITHIN_DEG), sum(b < VIEW_WITHIN_DEG)
    med_a, med_b = float(np.median(a)), float(np.median(b))
    s_a = float(np.median([e.seconds for e in ours]))
    s_b = float(np.median([e.seconds for e in theirs]))
    return [
        TargetCheck(5, f"{step:g} deg: views within {VIEW_WITHIN_DEG:g} deg, scanalign vs classical "
                       "(at least as many)", f"{within_a} vs {within_b}", within_a >= within_b),
        TargetCheck(5, f"{step:g} deg: median view error, deg (lower than classical)",
                    f"{med_a:.3f} vs {med_b:.3f}", med_a < med_b),
        TargetCheck(5, f"{step:g} deg: median time, s (less than classical)",
                    f"{s_a:.2f} vs {s_b:.2f}", s_a < s_b),
    ]


def _at_most(issue: int, target: str, value: float, limit: float, digits: int,
             strict: bool = False) -> TargetCheck:
    met = value < limit if strict else value <= limit
    word = "under" if strict else "at most"
    return TargetCheck(issue, f"{target} ({word} {limit:g})", f"{value:.{digits}f}", bool(met))


def _outcome(record: PairRecord, method: str):
    return next(o for o in record.outcomes if o.method == method)


def _errors(record: PairRecord, method: str):
    return _outcome(record, method).errors


def _has(records: Sequence[PairRecord], method: str) -> bool:
    return all(any(o.method == method for o in r.outcomes) for r in records)


def targets_table(checks: Sequence[TargetCheck]) -> Table:
    """The checks as a table, unmet targets marked NO."""
    rows = tuple((str(c.issue), c.target, c.measured, "yes" if c.met else "NO") for c in checks)
    return Table("Targets of the issues", ("issue", "target", "measured", "met"), rows,
                 "every figure above is also in the tables below; 'classical': FPFH + RANSAC, "
                 "coarse-to-fine ICP, pose graph with the loop edge")
