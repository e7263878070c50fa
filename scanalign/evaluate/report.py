"""Results as tables (rendered by the CLI with rich, or as markdown), JSON and files.

A `Table` holds formatted cells only; every figure in it is also in the JSON
(`to_jsonable` of the evaluation, in the same units: recall and Fl in %, errors in
degrees, px, % of the object size, unit-cube units, seconds).
"""

from __future__ import annotations

import dataclasses
import math
import platform
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scanalign.evaluate.metrics import RECALL_LEVELS_DEG, STEP_BIN_EDGES_DEG, STRICT_AE_PCT
from scanalign.evaluate.network_steps import (
    BEST_OF,
    STEP_METHODS,
    WITHIN_DEG,
    NetworkStep,
    median_deg,
    within_pct,
)
from scanalign.evaluate.pairs import PairEvaluation
from scanalign.evaluate.sequences import WITHOUT_JOINT, SequenceEvaluation
from scanalign.evaluate.summary import ALL, GroupSummary
from scanalign.io.atomic import write_bytes, write_json
from scanalign.pipeline import CHAIN_METHOD, FIXED_STEP_METHOD, TURNTABLE_METHOD, StageTimes
from scanalign.register import AGREED_METHOD, GLOBAL_METHOD

METHOD_FAMILIES = ("network", "FPFH + RANSAC", "agreed starts", "turntable step", "chained odometry",
                   "other")

DEFINITIONS = {
    "RRE": "rotation error arccos((tr(R^T R_gt) - 1) / 2), degrees",
    "AE": "mean distance of R x + t to R_gt x + t_gt over the view-0 points with a "
          "ground-truth correspondence; 'cube': in the network's unit-cube space (the "
          "paper's AE), '%': in % of the object size (bounding-box diagonal)",
    "TE": "||t - t_gt|| of T_1_from_0 in % of the object size",
    "recall": f"R@{RECALL_LEVELS_DEG[0]:g}: RRE < {RECALL_LEVELS_DEG[0]:g} deg and AE < "
              f"{STRICT_AE_PCT:g} % of size; R@{RECALL_LEVELS_DEG[1]:g}, R@{RECALL_LEVELS_DEG[2]:g}: "
              "RRE below that many degrees; % of pairs, failures count as misses",
    "medians": "over all pairs, a failure counting as infinite ('-' when over half failed); "
               "AE cube mean over the pairs the method did not fail on",
    "EPE": "mean end-point error of the network's flow in px; visible: points seen in both "
           "views (sparse ground truth), occluded: only in the dense ground truth; Fl: % "
           "of pixels with EPE > 3 px and > 5 % of the true flow",
    "step bins": "each pair's true rotation to the nearest of 15/30/45/60/90 deg (edges "
                 + ", ".join(f"{e:g}" for e in STEP_BIN_EDGES_DEG) + " deg)",
    "time": "seconds per pair, shared work (the network's pass, clouds) charged to each "
            "method using it",
}


@dataclass(frozen=True)
class Table:
    """title; columns: header texts; rows: formatted cells; note: a line under it."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    note: str = ""


def fmt(value: float | int | None, digits: int) -> str:
    """A figure with `digits` decimals; '-' for None or non-finite."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def _light_title(light: str) -> str:
    return "all pairs" if light == ALL else f"{light} light"


def pair_tables(evaluation: PairEvaluation) -> list[Table]:
    """Flow per light mode, poses per light mode, recall at 2 deg per step bin and light."""
    lights = [g for g in evaluation.groups if g.step_bin is None]
    tables = []
    flows = [g for g in lights if g.flow is not None]
    if flows:
        tables.append(Table(
            "Network flow (EPE px)", ("light", "pairs", "EPE visible", "EPE occluded",
                                      "Fl visible %", "Fl occluded %"),
            tuple((_light_title(g.light), str(g.flow.pairs), fmt(g.flow.epe_visible, 2),
                   fmt(g.flow.epe_occluded, 2), fmt(g.flow.fl_visible, 1),
                   fmt(g.flow.fl_occluded, 1)) for g in flows),
            f"EPE at the {evaluation.flow_resolution}"))
    tables += [_pose_table(g) for g in lights]
    tables += [_step_table(evaluation, g.light) for g in lights]
    return tables


def _pose_table(group: GroupSummary) -> Table:
    strict, loose, coarse = RECALL_LEVELS_DEG
    columns = ("method", "pairs", "fail", f"R@{strict:g}", f"R@{loose:g}", f"R@{coarse:g}",
               "RRE med", "AE cube mean", "AE cube med", "AE % med", "TE % med", "s/pair")
    rows = tuple((m.method, str(m.pairs), str(m.failures), fmt(m.recall_2, 1), fmt(m.recall_5, 1),
                  fmt(m.recall_15, 1), fmt(m.rre_median_deg, 2), fmt(m.ae_cube_mean, 4),
                  fmt(m.ae_cube_median, 4), fmt(m.ae_pct_median, 2), fmt(m.te_pct_median, 2),
                  fmt(m.seconds_mean, 3)) for m in group.methods)
    return Table(f"Poses, {_light_title(group.light)} ({group.pairs} pairs)", columns, rows)


def _step_table(evaluation: PairEvaluation, light: str) -> Table:
    groups = [g for g in evaluation.groups if g.light == light and g.step_bin is not None]
    columns = ("method", *(f"{g.step_bin} deg (n={g.pairs})" for g in groups))
    rows = tuple((name, *(fmt(g.method(name).recall_2, 1) for g in groups))
                 for name in evaluation.methods)
    return Table(f"Recall R@{RECALL_LEVELS_DEG[0]:g} (%) per step size, {_light_title(light)}",
                 columns, rows)


def sequence_tables(evaluation: SequenceEvaluation) -> list[Table]:
    """The figures of one sequence, then its registered pairs."""
    e = evaluation
    chained = e.trajectory_chained
    rows = [("views aligned", f"{len(e.aligned_views)}/{e.n_views}"),
            ("loop closed", "yes" if e.loop_closed else "no"),
            ("ATE rotation RMSE (deg)", fmt(e.trajectory.rotation_rmse_deg, 3)),
            ("ATE translation RMSE (% size)", fmt(e.trajectory.translation_rmse_pct, 3)),
            ("chained ATE rotation RMSE (deg)", fmt(chained and chained.rotation_rmse_deg, 3)),
            ("chained ATE translation RMSE (% size)", fmt(chained and chained.translation_rmse_pct, 3))]
    for label, drift in (("chained", e.drift.before), ("final", e.drift.after)):
        rows += [(f"loop drift {label}, RRE (deg)", fmt(drift and drift.rre_deg, 3)),
                 (f"loop drift {label}, AE (% size)", fmt(drift and drift.ae_pct, 3))]
    if e.surface is not None:
        s = e.surface
        rows += [("cloud-to-mesh median (% size)", fmt(s.median_pct, 3)),
                 ("cloud-to-mesh p90 (% size)", fmt(s.p90_pct, 3)),
                 ("Chamfer (% size)", fmt(s.chamfer_pct, 3))]
    rows += [("object size (scene units)", fmt(e.object_size, 4)), ("align time (s)", fmt(e.seconds, 2))]
    summary = Table(f"Sequence {e.folder}", ("figure", "value"), tuple(rows),
                    f"pose hypotheses: {e.estimator}; world: {e.world}")
    pairs = Table("Registered pairs", ("pair", "kind", "method", "registered", "RRE", "AE %",
                                       "AE cube"),
                  tuple((f"{p.source}->{p.target}", p.kind, p.method,
                         "yes" if p.registered else ("pruned" if p.pruned else "no"),
                         fmt(p.errors.rre_deg, 3), fmt(p.errors.ae_pct, 3),
                         fmt(p.errors.ae_cube, 4)) for p in e.pairs))
    return [summary, pairs]


def sequences_table(evaluations: Sequence[SequenceEvaluation],
                    title: str = "Turntable sequences (align)") -> Table:
    """One row per sequence (for the benchmark)."""
    rows = []
    for e in evaluations:
        s = e.surface
        rows.append((Path(e.folder).name, short_pipeline(e.estimator),
                     f"{len(e.aligned_views)}/{e.n_views}",
                     "yes" if e.loop_closed else "no", fmt(e.trajectory.rotation_rmse_deg, 2),
                     fmt(e.trajectory.translation_rmse_pct, 2),
                     fmt(e.drift.before and e.drift.before.rre_deg, 2),
                     fmt(e.drift.after and e.drift.after.rre_deg, 2),
                     fmt(s and s.median_pct, 2), fmt(s and s.p90_pct, 2), fmt(s and s.chamfer_pct, 2),
                     fmt(e.seconds, 1)))
    columns = ("sequence", "pipeline", "aligned", "loop", "ATE rot deg", "ATE trans %", "drift before deg",
               "drift after deg", "mesh median %", "mesh p90 %", "Chamfer %", "s")
    return Table(title, columns, tuple(rows),
                 "% of the object size; drift: RRE of the last view's pose relative to view 0")


def short_pipeline(estimator: str) -> str:
    """An estimator name without its weights path or stage list ("network", "classical",
    "classical + scanalign stages"), keeping an ablation's "without joint refinement"."""
    short = estimator.split(" (")[0].split(":")[0]
    return f"{short}, {WITHOUT_JOINT}" if estimator.endswith(WITHOUT_JOINT) else short


def turntable_step_deg(n_views: int) -> float:
    """The step of a full turn in `n_views` views, as the tables group by it."""
    return round(360.0 / n_views, 1)


def by_turntable_step(items: Sequence) -> dict[float, list]:
    """Items with an `n_views` (sequence evaluations, network steps) grouped by the
    turntable step of their sequence."""
    groups: dict[float, list] = {}
    for item in items:
        groups.setdefault(turntable_step_deg(item.n_views), []).append(item)
    return groups


def view_errors_deg(evaluations: Sequence[SequenceEvaluation]) -> np.ndarray:
    """(N,) rotation error of every view of the evaluations, in order; infinite where a
    view was left unaligned."""
    return np.array([e.trajectory.per_view_deg.get(k, np.inf)
                     for e in evaluations for k in range(e.n_views)])


def all_views_within(evaluation: SequenceEvaluation, within_deg: float) -> bool:
    """Whether every view of the sequence is aligned within `within_deg` degrees."""
    return bool(np.all(view_errors_deg([evaluation]) < within_deg))


def _by_step_and_pipeline(evaluations: Sequence[SequenceEvaluation]):
    """((turntable step, pipeline name), its evaluations), by step, then name."""
    groups: dict[tuple[float, str], list[SequenceEvaluation]] = {}
    for e in evaluations:
        groups.setdefault((turntable_step_deg(e.n_views), e.estimator), []).append(e)
    return sorted(groups.items(), key=lambda item: item[0])


def pipelines_table(evaluations: Sequence[SequenceEvaluation], within_deg: float = 1.0,
                    title: str = "Turntable sequences: scanalign against the classical pipeline") -> Table:
    """Per turntable step and pipeline (network or classical), over the sequences: views
    within `within_deg` of the ground truth, sequences with every view within it, the
    median view rotation error and the median time of `align`."""
    rows = []
    for (step, name), group in _by_step_and_pipeline(evaluations):
        errors = view_errors_deg(group)
        within = int(np.sum(errors < within_deg))
        all_within = sum(all_views_within(e, within_deg) for e in group)
        rows.append((f"{step:g}", name, str(len(group)), f"{within}/{len(errors)}",
                     f"{all_within}/{len(group)}", fmt(float(np.median(errors)), 2),
                     fmt(float(np.median([e.seconds for e in group])), 1)))
    columns = ("step deg", "pipeline", "sequences", f"views < {within_deg:g} deg",
               f"sequences all < {within_deg:g} deg", "median view error deg", "median s")
    return Table(title, columns, tuple(rows),
                 "view error: orientation error of a view's world pose after aligning the world "
                 "frames; a view left unaligned counts as infinite")


def stage_times_table(evaluations: Sequence[SequenceEvaluation],
                      title: str = "Turntable sequences: time of each stage") -> Table:
    """Per turntable step and pipeline, over the sequences: the median seconds of reading
    the views and of each stage of `align`, and of the two together (median and slowest).
    Stages a pipeline does not run show 0; a run that aligned nothing has no stage times
    (its time until it gave up counts in the totals only)."""
    stages = [f.name for f in dataclasses.fields(StageTimes)]
    rows = []
    for (step, name), group in _by_step_and_pipeline(evaluations):
        read = fmt(_median_of_measured([e.read_seconds for e in group]), 2)
        cells = [fmt(_median_of_measured([getattr(e.times, stage) for e in group if e.times]), 2)
                 for stage in stages]
        totals = [e.seconds_with_reading for e in group]
        rows.append((f"{step:g}", name, str(len(group)), read, *cells,
                     fmt(float(np.median(totals)), 2), fmt(float(np.max(totals)), 2)))
    columns = ("step deg", "pipeline", "sequences", "read", *stages, "median total", "slowest total")
    return Table(title, columns, tuple(rows),
                 "seconds, medians over the sequences (a stage over those that reached it); "
                 "read: the views from disk; total: reading and every stage of align (loading "
                 "the network not counted)")


def _median_of_measured(values: list[float]) -> float:
    """The median of the finite values; NaN when there are none."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.median(finite)) if finite else math.nan


def method_family(method: str) -> str:
    """Where the pose that registered a pair came from, as `pair_methods_table` groups
    it: the network's start poses (net-*), FPFH + RANSAC, the turntable step (refined by
    ICP or not), the chained odometry (loop edges), or other (the identity); agreed
    starts: the pose that starts of independent origins came to (pair.AGREED_METHOD)."""
    if method.startswith("net-"):
        return "network"
    if method == GLOBAL_METHOD:
        return "FPFH + RANSAC"
    if method == AGREED_METHOD:
        return "agreed starts"
    if method in (TURNTABLE_METHOD, FIXED_STEP_METHOD):
        return "turntable step"
    if method == CHAIN_METHOD:
        return "chained odometry"
    return "other"


def pair_methods_table(evaluations: Sequence[SequenceEvaluation]) -> Table:
    """Per turntable step and pipeline: how many of the registered pairs (odometry and
    loop edges) each kind of start pose registered, and how many pairs none did."""
    rows = []
    for (step, name), group in _by_step_and_pipeline(evaluations):
        pairs = [p for e in group for p in e.pairs]
        counts = {family: 0 for family in METHOD_FAMILIES}
        for p in pairs:
            if p.registered:
                counts[method_family(p.method)] += 1
        unregistered = sum(not p.registered for p in pairs)
        rows.append((f"{step:g}", name, str(len(pairs)), *(str(counts[f]) for f in METHOD_FAMILIES),
                     str(unregistered)))
    return Table("Turntable sequences: what registered each pair",
                 ("step deg", "pipeline", "pairs", *METHOD_FAMILIES, "not registered"),
                 tuple(rows),
                 "the start pose of the ICP result each pair kept; network: its Procrustes, "
                 "3 Step or refined pose; agreed starts: the pose that two failed starts of "
                 "independent origins (the network, FPFH + RANSAC, the chain) came to; "
                 "turntable step: the step most pairs share, with or without ICP; "
                 "chained odometry: the loop edge started from the chain")


def network_steps_table(steps: Sequence[NetworkStep],
                        title: str = "Turntable steps: the network alone, before ICP",
                        note: str = "every consecutive pair of the sequences above, "
                                    "the loop pair included") -> Table:
    """Per turntable step size: the share of pairs each network pose has within
    WITHIN_DEG before ICP (and the better of 3 Step and Procrustes), and their medians."""
    groups = by_turntable_step(steps)
    best = " or ".join(BEST_OF)
    columns = ("step deg", "pairs", *(f"{m} < {WITHIN_DEG:g} deg %" for m in STEP_METHODS),
               f"{best} < {WITHIN_DEG:g} deg %", *(f"{m} median deg" for m in STEP_METHODS))
    rows = tuple((f"{size:g}", str(len(group)), *(fmt(within_pct(group, (m,)), 1) for m in STEP_METHODS),
                  fmt(within_pct(group, BEST_OF), 1), *(fmt(median_deg(group, m), 2) for m in STEP_METHODS))
                 for size, group in sorted(groups.items()))
    return Table(title, columns, rows, note)


def to_markdown(tables: Sequence[Table]) -> str:
    """Tables as markdown (a heading, a pipe table and the note each)."""
    parts = []
    for table in tables:
        lines = [f"#### {table.title}", "", "| " + " | ".join(table.columns) + " |",
                 "|" + "|".join(" --- " for _ in table.columns) + "|"]
        lines += ["| " + " | ".join(row) + " |" for row in table.rows]
        if table.note:
            lines += ["", table.note]
        parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"


def definitions_markdown() -> str:
    return "\n".join(f"- {key}: {text}" for key, text in DEFINITIONS.items()) + "\n"


def to_jsonable(value):
    """Dataclasses, arrays, tuples, paths and numpy scalars -> JSON values; inf/NaN -> None."""
    if dataclasses.is_dataclass(value):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def versions() -> dict[str, str]:
    """Versions of the software that made the figures."""
    import cv2
    import open3d
    import torch

    import scanalign

    return {"scanalign": scanalign.__version__, "torch": torch.__version__,
            "open3d": open3d.__version__, "numpy": np.__version__, "opencv": cv2.__version__,
            "python": platform.python_version()}


def report_json(kind: str, evaluation, seed: int, **extra) -> dict:
    """The JSON document: kind ('pairs', 'sequence', 'benchmark'), seed, versions, the
    definitions of every figure and the evaluation itself."""
    return {"kind": kind, "seed": seed, "versions": versions(), "definitions": DEFINITIONS,
            **{k: to_jsonable(v) for k, v in extra.items()}, "evaluation": to_jsonable(evaluation)}


def write_report_json(path: Path, document: dict) -> None:
    write_json(Path(path), document)


def write_markdown(path: Path, tables: Sequence[Table], header: str = "") -> None:
    text = (header + "\n" if header else "") + to_markdown(tables) + "\n" + definitions_markdown()
    write_bytes(Path(path), text.encode())
