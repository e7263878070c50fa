"""The issues' targets decided from benchmark figures: each flips at its threshold."""

import dataclasses
import math

from scanalign.evaluate.metrics import PoseErrors
from scanalign.evaluate.network_steps import NetworkStep
from scanalign.evaluate.pairs import MethodOutcome, PairRecord
from scanalign.evaluate.sequences import CLASSICAL
from scanalign.evaluate.targets import (
    align_targets,
    benchmark_targets,
    large_targets,
    network_targets,
    targets_table,
)


def errors(rre_deg: float, ae_cube: float) -> PoseErrors:
    return PoseErrors(rre_deg, 0.0, 0.0, 0.0, ae_cube, 0.0)


def record(light: str, angle: float, three: tuple[float, float], procrustes: float,
           seconds: float = 0.1) -> PairRecord:
    """A pair whose 3 Step pose has (RRE, AE cube) `three` and Procrustes RRE `procrustes`."""
    return PairRecord("s", "o", light, angle, 45, 1.0, 1.0, None, (
        MethodOutcome("net-3step", errors(*three), seconds),
        MethodOutcome("net-procrustes", errors(procrustes, 0.05), seconds)))


def by_target(checks) -> dict[str, tuple[str, bool]]:
    return {c.target.split(" (")[0] if "inference" not in c.target else "inference":
            (c.measured, c.met) for c in checks}


def test_network_targets_use_only_their_pairs():
    records = [record("inconsistent", 45.0, (3.0, 0.030), 9.0),
               record("inconsistent", 50.0, (9.0, 0.034), 4.0),
               record("inconsistent", 80.0, (90.0, 0.9), 90.0),   # outside 30-60: ignored
               record("consistent", 45.0, (2.0, 0.020), 2.0)]
    checks = network_targets(records)
    assert [c.issue for c in checks] == [4, 4, 4, 4]
    ae, best, consistent, inference = checks
    assert "n=2" in ae.target and ae.measured == "0.0320" and ae.met
    assert best.measured == "100.0" and best.met      # each pair has one of the two < 5 deg
    assert consistent.measured == "0.0200" and consistent.met
    assert inference.measured == "0.100" and inference.met


def test_network_targets_fail_past_the_thresholds():
    records = [record("inconsistent", 45.0, (3.0, 0.036), 9.0, seconds=0.6),
               record("inconsistent", 50.0, (9.0, math.inf), 6.0, seconds=0.6),  # failed: worst
               record("consistent", 45.0, (2.0, 0.024), 2.0, seconds=0.6)]
    ae, best, consistent, inference = network_targets(records)
    assert not ae.met and ae.measured == "inf"
    assert best.measured == "50.0" and not best.met
    assert not consistent.met and not inference.met


def test_flip_averaged_poses_get_their_own_rows():
    plain = [record("inconsistent", 45.0, (9.0, 0.040), 9.0), record("consistent", 45.0, (2.0, 0.030), 2.0)]
    flipped = [dataclasses.replace(r, outcomes=r.outcomes + (
        MethodOutcome("net-3step-flipavg", errors(3.0, 0.030), 0.3),
        MethodOutcome("net-procrustes-flipavg", errors(9.0, 0.05), 0.3))) for r in plain]
    assert len(network_targets(plain)) == 4
    checks = network_targets(flipped)
    assert len(checks) == 8 and all("flip-averaged" in c.target for c in checks[4:])
    assert [c.met for c in checks[:3]] == [False, False, False]   # the plain poses
    ae, best, consistent, inference = checks[4:]
    assert ae.measured == "0.0300" and ae.met and best.measured == "100.0"
    assert consistent.measured == "0.0300" and not consistent.met
    assert inference.measured == "0.300" and inference.met


def test_align_targets(sequence_evaluation):
    n = sequence_evaluation.n_views   # a 4-view, 90-degree turntable

    def run(estimator, view_deg, seconds, surface_pct=0.1):
        trajectory = dataclasses.replace(sequence_evaluation.trajectory, per_view_deg=view_deg)
        surface = dataclasses.replace(sequence_evaluation.surface, median_pct=surface_pct)
        return dataclasses.replace(sequence_evaluation, estimator=estimator, trajectory=trajectory,
                                   seconds=seconds, surface=surface, aligned_views=tuple(view_deg))

    good = {k: 0.2 for k in range(n)}
    ours = [run("network (w)", good, 2.0)] * 4 + [run("network (w)", good | {1: 3.0}, 2.0)]
    theirs = [run(CLASSICAL, {k: 0.3 for k in range(n) if k != 2}, 1.0)] * 5
    steps = [NetworkStep("s", 8, 0, 1, {"3step": 9.0, "procrustes": 4.0, "refined": 1.0}),
             NetworkStep("s", 8, 1, 2, {"3step": 9.0, "procrustes": 9.0, "refined": 1.0})]
    # The benchmark's ablation without the joint refinement is no figure of align's.
    ablation = [run("network (w), without joint refinement", {k: 5.0 for k in range(n)}, 0.5)] * 5
    checks = by_target(align_targets(ours + ablation + theirs, steps))
    assert checks[f"{n} x 90 deg: sequences with every view within 1 deg"] == ("4/5", True)
    network_alone = next(v for k, v in checks.items() if k.startswith("network alone"))
    assert network_alone == ("100.0", True)       # the refined pose, fixed in advance
    assert checks["cloud-to-mesh median, worst of the 5 fully aligned sequences"] == ("0.100", True)
    assert checks["90 deg: views within 1 deg, scanalign vs classical"] == ("19 vs 15", True)
    assert checks["90 deg: median view error, deg"] == ("0.200 vs 0.300", True)
    assert checks["90 deg: median time, s"] == ("2.00 vs 1.00", False)
    # Two of five off by 3 degrees: 3 of 5 is under the 8 of 10 asked for.
    worse = ours[:3] + [ours[-1]] * 2
    steps_off = [dataclasses.replace(s, rre_deg={**s.rre_deg, "refined": 6.0}) for s in steps]
    checks = by_target(align_targets(worse + theirs, steps_off[:1] + steps))
    assert checks[f"{n} x 90 deg: sequences with every view within 1 deg"] == ("3/5", False)
    network_alone = next(v for k, v in checks.items() if k.startswith("network alone"))
    assert network_alone == ("66.7", False)


def test_the_large_time_target_takes_the_slowest_and_counts_an_unmeasured_one_as_too_slow(
        sequence_evaluation):
    def run(n_views, seconds, read, estimator="network (w)"):
        return dataclasses.replace(sequence_evaluation, n_views=n_views, seconds=seconds,
                                   read_seconds=read, estimator=estimator)

    eight = [run(8, 3.0, 0.2), run(8, 9.5, 0.3), run(4, 30.0, 0.1), run(8, 60.0, 0.1, CLASSICAL)]
    (time, aligned) = large_targets(eight, "640x480")
    assert time.target.startswith("8 x 45 deg at 640x480: slowest of 2 sequences")
    assert (time.measured, time.met) == ("9.8", True)   # the 4-view and classical runs left out
    assert aligned.issue == 5 and aligned.measured.endswith("/2")
    (time, _) = large_targets([*eight, run(8, 1.0, math.nan)], "640x480")
    assert (time.measured, time.met) == ("inf", False)
    assert large_targets([run(4, 1.0, 0.1)], "640x480") == []


def test_targets_table_marks_what_is_not_met():
    checks = benchmark_targets([record("inconsistent", 45.0, (3.0, 0.05), 9.0)], [], [])
    table = targets_table(checks)
    assert table.rows[0][0] == "4" and table.rows[0][-1] == "NO"
    # no consistent-light pair, no sequence: those targets are not decided, not "met"
    assert len(table.rows) == 3 and not any("), consistent light" in row[1] for row in table.rows)
