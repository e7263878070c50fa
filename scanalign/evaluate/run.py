"""What `scanalign eval PATH --gt` does, as library calls: tell a pair dataset, a pair scene
and a sequence (or an RGB-D recording) apart, evaluate it, and write the JSON / markdown /
plot outputs."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from scanalign.errors import InputError
from scanalign.evaluate.pairs import PairEvaluation, evaluate_pairs, evaluate_scenes, rotation_errors
from scanalign.evaluate.plot import FINE_THRESHOLDS_DEG, THRESHOLDS_DEG, plot_recall
from scanalign.evaluate.report import (
    Table,
    pair_tables,
    report_json,
    sequence_tables,
    short_pipeline,
    write_markdown,
    write_report_json,
)
from scanalign.evaluate.sequences import AlignChoice, SequenceEvaluation, evaluate_poses
from scanalign.io.atomic import all_or_nothing
from scanalign.io.dataset import is_dataset
from scanalign.io.rgbd import DEFAULT_DEPTH_SCALE
from scanalign.isolate import Isolation

Evaluation = PairEvaluation | SequenceEvaluation
Progress = Callable[[str, int, int, str], None]


def evaluate_path(path: Path, split: str = "test", methods: Sequence[str] | None = None,
                  weights: Path | None = None, limit: int | None = None, seed: int = 0,
                  progress: Progress | None = None,
                  depth_scale: float = DEFAULT_DEPTH_SCALE,
                  poses: Path | None = None,
                  choice: AlignChoice | None = None,
                  isolation: Isolation | None = None) -> Evaluation:
    """A dataset folder (its `split`) or one pair scene -> PairEvaluation; a sequence
    folder or an RGB-D recording -> SequenceEvaluation (`methods` and `limit` apply to
    pairs only, `depth_scale` to recordings, `isolation` to sequences), of `align` run on
    it with `choice`'s options, or of the poses report `poses` when given (sequences only)."""
    path = Path(path)
    choice = choice or AlignChoice()
    if not path.exists():
        raise InputError(f"{path}: does not exist")
    dataset = path.is_dir() and is_dataset(path)
    pairs = dataset or (path / "flow0.png").is_file()
    if choice != AlignChoice():
        if poses is not None:
            raise InputError(f"{poses}: a poses report is scored as it is; align's options "
                             "(--pose, --loop, --skip-edges, --no-turntable, --no-joint) do not apply")
        if pairs:
            raise InputError(f"{path}: align's options (--pose, --loop, --skip-edges, "
                             "--no-turntable, --no-joint) apply to sequences, and this is pairs")
    if pairs and isolation is not None and isolation.active:
        raise InputError(f"{path}: --depth-range and --remove-plane apply to sequences and "
                         "recordings, and this is pairs")
    if poses is not None:
        if pairs:
            raise InputError(f"{path}: --poses scores a sequence's poses report, and this is pairs")
        if weights is not None or methods or limit is not None:
            raise InputError(f"{poses}: a poses report is scored as it is; --weights, --methods "
                             "and --limit do not apply")
        return evaluate_poses(path, poses, seed, depth_scale, isolation)
    if dataset:
        return evaluate_pairs(path, split, methods, weights, limit, seed, progress)
    if pairs:
        return evaluate_scenes([path], methods, weights, seed, progress)
    if methods:
        raise InputError(f"{path}: --methods applies to pair datasets; a sequence is aligned "
                         "by `align` (with the network when weights are found)")
    if limit is not None:
        raise InputError(f"{path}: --limit applies to pair datasets; a sequence is evaluated whole")
    return choice.evaluate(path, weights, seed, progress, depth_scale, isolation)


def tables(evaluation: Evaluation) -> list[Table]:
    if isinstance(evaluation, PairEvaluation):
        return pair_tables(evaluation)
    return sequence_tables(evaluation)


def write_outputs(evaluation: Evaluation, seed: int, json_path: Path | None = None,
                  markdown_path: Path | None = None, plot_path: Path | None = None) -> None:
    """The JSON (every figure, versions, seed), the markdown tables and the recall plot:
    all of those asked for, or none (an OutputError naming the file that could not be
    written)."""
    kind = "pairs" if isinstance(evaluation, PairEvaluation) else "sequence"
    with all_or_nothing():
        if json_path is not None:
            write_report_json(json_path, report_json(kind, evaluation, seed))
        if markdown_path is not None:
            write_markdown(markdown_path, tables(evaluation))
        if plot_path is not None:
            sequence = isinstance(evaluation, SequenceEvaluation)
            plot_recall(recall_panels(evaluation), plot_path,
                        FINE_THRESHOLDS_DEG if sequence else THRESHOLDS_DEG)


def recall_panels(evaluation: Evaluation) -> dict:
    """Plot panels: all pairs and each light mode per method; a sequence's pairs under the
    name of what posed them ("network", "classical", "poses file", ...)."""
    if isinstance(evaluation, SequenceEvaluation):
        return {Path(evaluation.folder).name: {short_pipeline(evaluation.estimator):
                                               [p.errors.rre_deg for p in evaluation.pairs]}}
    lights = [g.light for g in evaluation.groups if g.step_bin is None]
    return {("all pairs" if light == "all" else f"{light} light"): rotation_errors(evaluation, light)
            for light in lights}
