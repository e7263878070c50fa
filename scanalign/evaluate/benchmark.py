"""The benchmark: render a fixed, seeded test set (if missing), evaluate every method on it
and write the results table (markdown + JSON + recall plot).

The set: pair scenes of the test objects (unseen in training) in both light modes (each
pair draws its light mode), in angle ranges of 10-30, 30-60 and 60-100 degrees by default, and
turntable sequences of the test objects: 8 views 45 degrees apart, plus 5 views at 72
and 4 views at 90 degrees, alternating inconsistent and consistent light; optionally the
same sequences again as a depth sensor would see them (SENSOR), to show what noise and
holes cost, at the set's size and at a depth camera's 640x480; and clean sequences at
640x480, for the time of a full-size sequence.

Run: python -m scanalign.evaluate.benchmark [--out data/benchmark] [--pairs 240] ...
(--help lists the options); the printed command reproduces the table exactly.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from scanalign.errors import InputError, ScanalignError
from scanalign.evaluate.methods import METHOD_NAMES, load_network
from scanalign.evaluate.network_steps import NetworkStep, network_steps
from scanalign.evaluate.pairs import PairEvaluation, evaluate_scenes
from scanalign.evaluate.plot import plot_recall
from scanalign.evaluate.report import (
    network_steps_table,
    pair_methods_table,
    pair_tables,
    pipelines_table,
    report_json,
    sequences_table,
    stage_times_table,
    to_markdown,
    write_markdown,
    write_report_json,
)
from scanalign.evaluate.run import recall_panels
from scanalign.evaluate.sequences import SequenceEvaluation, default_options, evaluate_sequence
from scanalign.evaluate.targets import benchmark_targets, targets_table
from scanalign.io.dataset import list_scenes
from scanalign.io.paths import readable
from scanalign.register.network import refine_weights_for, require_weights
from scanalign.synth import PairOptions, Realism, render_dataset, render_sequence

SENSOR = Realism(depth_noise=0.008, grazing_deg=70.0, dropout=0.05)
"""A depth sensor's faults on the sensor sets: range noise of 2 mm at the turntable's
0.5 m (8 mm at 1 m, growing with range squared), no depth where a surface is seen at more
than 70 degrees, 5 % of the pixels lost in holes; and no normal<k>.png, so that the
normals are computed from the noisy depth, as for a recording."""


@dataclass(frozen=True)
class BenchmarkConfig:
    """pairs: total pair scenes, split evenly over `ranges` ((min, max) degrees);
    sequences: (views, step_deg, count) turntable sets; sensor_sequences: sets of the same
    sequences (the same objects, light and seeds) seen with SENSOR's faults; size:
    (width, height) px of every rendering; large_sequences: the same sets rendered at
    large_size instead (a depth camera's frames, for the time `align` takes on them);
    sensor_large_sequences: sensor sets rendered at large_size, where the same noise spans
    several point spacings;
    weights: None = the default weights; methods: None = all."""

    out: Path = Path("data/benchmark")
    pairs: int = 240
    ranges: tuple[tuple[float, float], ...] = ((10.0, 30.0), (30.0, 60.0), (60.0, 100.0))
    sequences: tuple[tuple[int, float, int], ...] = ((8, 45.0, 10), (5, 72.0, 10), (4, 90.0, 10))
    sensor_sequences: tuple[tuple[int, float, int], ...] = ()
    size: tuple[int, int] = (160, 128)
    sensor_large_sequences: tuple[tuple[int, float, int], ...] = ()
    large_size: tuple[int, int] = (640, 480)
    large_sequences: tuple[tuple[int, float, int], ...] = ()
    seed: int = 0
    workers: int = 2
    weights: Path | None = None
    methods: tuple[str, ...] | None = None


def sensor_title(size: str = "") -> str:
    """The sensor sets' table title; `size` names the large sets' image size."""
    seen = f"sensor noise and holes, {size}" if size else "sensor noise and holes"
    return f"Turntable sequences with {seen}: scanalign against the classical pipeline"


@dataclass(frozen=True)
class BenchmarkResult:
    """The evaluated pairs and sequences, the network alone on the sequences' steps
    (empty without weights), the sensor sets' sequences (at the set's size and large),
    the network alone on the steps of the sensor sets at the set's size, the seconds
    each part took, and the clean sequences at the large size."""

    pairs: PairEvaluation
    sequences: tuple[SequenceEvaluation, ...]
    network_steps: tuple[NetworkStep, ...]
    seconds_pairs: float
    seconds_sequences: float
    sensor_sequences: tuple[SequenceEvaluation, ...] = ()
    sensor_large_sequences: tuple[SequenceEvaluation, ...] = ()
    sensor_network_steps: tuple[NetworkStep, ...] = ()
    large_sequences: tuple[SequenceEvaluation, ...] = ()


def pairs_per_range(config: BenchmarkConfig) -> int:
    return max(1, config.pairs // len(config.ranges))


def pair_folders(config: BenchmarkConfig) -> list[Path]:
    return [config.out / f"pairs-{lo:g}-{hi:g}" for lo, hi in config.ranges]


SEQUENCE_KINDS = ("clean", "sensor", "sensor-large", "large")
"""The kinds of turntable sets: as rendered, seen by SENSOR at the set's size, seen by
SENSOR at the large size, and as rendered at the large size."""


def _kind(config: BenchmarkConfig, kind: str):
    """(sets, folder tag, image size, realism) of one of SEQUENCE_KINDS."""
    return {"clean": (config.sequences, "", config.size, Realism()),
            "sensor": (config.sensor_sequences, "-sensor", config.size, SENSOR),
            "sensor-large": (config.sensor_large_sequences,
                             f"-sensor-{_size_text(config.large_size)}",
                             config.large_size, SENSOR),
            "large": (config.large_sequences, f"-{_size_text(config.large_size)}",
                      config.large_size, Realism())}[kind]


def sequence_folders(config: BenchmarkConfig, kind: str = "clean") -> list[tuple[Path, int, float, int]]:
    """(folder, views, step, index) of every sequence of one of SEQUENCE_KINDS; index i
    picks test object i."""
    sets, tag, _, _ = _kind(config, kind)
    return [(config.out / "sequences" / f"{views}x{step:g}{tag}-{i:02d}", views, step, i)
            for views, step, count in sets for i in range(count)]


def render(config: BenchmarkConfig, progress=None) -> None:
    """Render what is missing: each range's test split (resumed) and each sequence."""
    width, height = config.size
    for i, ((lo, hi), folder) in enumerate(zip(config.ranges, pair_folders(config))):
        options = PairOptions(width=width, height=height, min_angle=lo, max_angle=hi, light="mixed")
        # a seed per range: scene k of every range would otherwise draw the same light
        render_dataset(folder, "test", pairs_per_range(config), options, config.seed * 100 + i,
                       config.workers, resume=True, progress=progress)
    for kind in SEQUENCE_KINDS:
        _, _, size, realism = _kind(config, kind)
        sensor = realism != Realism()
        for folder, views, step, i in sequence_folders(config, kind):
            # A sensor sequence shares its seed, object and light with the clean one.
            seed = config.seed * 1000 + views * 100 + i
            if folder.is_dir():
                _check_sequence(folder, seed, size, realism)
            else:
                light = "inconsistent" if i % 2 == 0 else "consistent"
                render_sequence(folder, views, step, i, light, size, seed=seed, realism=realism)
            if sensor:  # normals from the noisy depth, as a recording gets them (again,
                # should a run have stopped between the rendering and this)
                for normals in folder.glob("normal*.png"):
                    normals.unlink()


def _check_sequence(folder: Path, seed: int, size: tuple[int, int], realism: Realism) -> None:
    """InputError unless an existing sequence was rendered with this seed, size and realism."""
    path = folder / "sequence.json"
    try:
        made = json.loads(path.read_text())
    except (OSError, ValueError):
        raise InputError(f"{path}: missing or unreadable; remove {folder} to render it again") from None
    if (made.get("seed") != seed or tuple(made.get("size", ())) != tuple(size)
            or made.get("realism", dataclasses.asdict(Realism())) != dataclasses.asdict(realism)):
        raise InputError(f"{folder}: rendered with another seed, size or sensor realism; "
                         "use another --out")


def run_benchmark(config: BenchmarkConfig, progress=None) -> BenchmarkResult:
    """Render (if missing), then evaluate the pairs and align every sequence."""
    require_weights(config.weights)   # before an hour's work that needs them
    render(config, progress)
    start = time.perf_counter()
    # a folder may hold more scenes from an earlier, larger run: take this run's
    scenes = [s for folder in pair_folders(config)
              for s in list_scenes(folder, "test")[:pairs_per_range(config)]]
    pairs = evaluate_scenes(scenes, config.methods, config.weights, config.seed, progress)
    middle = time.perf_counter()
    sequences = []
    for i, (folder, *_) in enumerate(sequence_folders(config)):
        sequences.append(evaluate_sequence(folder, config.weights, config.seed))
        # An ablation: what the joint refinement costs in time and buys in accuracy.
        sequences.append(evaluate_sequence(folder, config.weights, config.seed,
                                           options=dataclasses.replace(default_options(config.seed),
                                                                       joint=None)))
        sequences.append(evaluate_sequence(folder, seed=config.seed, classical=True))
        sequences.append(evaluate_sequence(folder, seed=config.seed, classical=True,
                                           scanalign_stages=True))
        if progress:
            progress("sequences", i + 1, len(sequence_folders(config)), folder.name)
    by_kind = {kind: _scanalign_and_classical(config, kind, progress) for kind in SEQUENCE_KINDS[1:]}
    seconds_sequences = time.perf_counter() - middle
    estimator, _ = load_network(config.weights)
    steps = {kind: tuple(step for folder, *_ in sequence_folders(config, kind)
                         for step in network_steps(folder, estimator))
             for kind in SEQUENCE_KINDS[:2]}
    return BenchmarkResult(pairs, tuple(sequences), steps["clean"], middle - start, seconds_sequences,
                           by_kind["sensor"], by_kind["sensor-large"], steps["sensor"],
                           by_kind["large"])


def _scanalign_and_classical(config: BenchmarkConfig, kind: str,
                             progress=None) -> tuple[SequenceEvaluation, ...]:
    """Each sequence of a kind aligned by scanalign, then by the classical pipeline."""
    folders = sequence_folders(config, kind)
    evaluations = []
    for i, (folder, *_) in enumerate(folders):
        evaluations.append(evaluate_sequence(folder, config.weights, config.seed))
        evaluations.append(evaluate_sequence(folder, seed=config.seed, classical=True))
        if progress:
            progress(f"{kind} sequences", i + 1, len(folders), folder.name)
    return tuple(evaluations)


def command_line(config: BenchmarkConfig) -> str:
    """The command that reproduces `config` (every option spelled out)."""
    args = ["python", "-m", "scanalign.evaluate.benchmark", "--out", str(config.out),
            "--pairs", str(config.pairs),
            "--ranges", ",".join(f"{lo:g}-{hi:g}" for lo, hi in config.ranges),
            "--sequences", _sets_text(config.sequences),
            *(["--sensor-sequences", _sets_text(config.sensor_sequences)]
              if config.sensor_sequences else []),
            *(["--sensor-large-sequences", _sets_text(config.sensor_large_sequences)]
              if config.sensor_large_sequences else []),
            *(["--large-sequences", _sets_text(config.large_sequences)]
              if config.large_sequences else []),
            *(["--large-size", _size_text(config.large_size)]
              if config.sensor_large_sequences or config.large_sequences else []),
            "--size", _size_text(config.size), "--seed", str(config.seed)]
    if config.weights is not None:
        args += ["--weights", str(config.weights)]
    if config.methods is not None:
        args += ["--methods", ",".join(config.methods)]
    return shlex.join(args)


def weights_text(weights: Path) -> str:
    """Which weights made the figures: the first poses' and the refined pose's passes'."""
    refine = refine_weights_for(Path(weights))
    # readable: the shipped refinement weights resolve to an absolute path.
    passes = "the same" if refine == Path(weights) else str(readable(refine))
    return f"weights {weights}, refinement passes {passes}"


def write_results(config: BenchmarkConfig, result: BenchmarkResult) -> str:
    """results.md, results.json and recall.png in `config.out`; returns the markdown."""
    folders = {e.folder for e in result.sequences}
    header = (f"Benchmark: {len(result.pairs.records)} test pairs, {len(folders)} "
              f"sequence{'s' if len(folders) != 1 else ''} ({_size_text(config.size)}, seed {config.seed}, "
              f"{weights_text(readable(require_weights(config.weights)))}).\n\n"
              f"Reproduce: `{command_line(config)}`\n")
    targets = benchmark_targets(result.pairs.records, result.sequences, result.network_steps,
                                result.large_sequences, _size_text(config.large_size))
    tables = [targets_table(targets), *pair_tables(result.pairs)]
    if result.sequences:
        tables += [pipelines_table(result.sequences), pair_methods_table(result.sequences),
                   sequences_table(result.sequences), stage_times_table(result.sequences)]
    if result.network_steps:
        tables.append(network_steps_table(result.network_steps))
    large = _size_text(config.large_size)
    for evaluations, title in (
            (result.sensor_sequences, sensor_title()),
            (result.sensor_large_sequences, sensor_title(large)),
            (result.large_sequences,
             f"Turntable sequences at {large}: scanalign against the classical pipeline")):
        if evaluations:
            tables += [pipelines_table(evaluations, title=title),
                       sequences_table(evaluations, title=f"{title} (align)"),
                       stage_times_table(evaluations, title=f"{title}: time of each stage")]
    if result.sensor_network_steps:
        tables.append(network_steps_table(
            result.sensor_network_steps,
            "Turntable steps with sensor noise and holes: the network alone, before ICP",
            f"every consecutive pair of the sensor sequences at {_size_text(config.size)}, "
            "the loop pair included"))
    write_markdown(config.out / "results.md", tables, header)
    write_report_json(config.out / "results.json", report_json(
        "benchmark", result, config.seed, command=command_line(config), targets=targets))
    plot_recall(recall_panels(result.pairs), config.out / "recall.png")
    return header + "\n" + to_markdown(tables)


def _ranges(text: str) -> tuple[tuple[float, float], ...]:
    """'30-60,60-100' -> ((30, 60), (60, 100))."""
    return tuple(tuple(float(x) for x in part.split("-")) for part in text.split(","))


def _sets_text(sets: tuple[tuple[int, float, int], ...]) -> str:
    """((8, 45, 10), (5, 72, 3)) -> '8x45x10,5x72x3'."""
    return ",".join(f"{v}x{s:g}x{n}" for v, s, n in sets)


def _size(text: str) -> tuple[int, int]:
    """'160x128' -> (160, 128)."""
    width, height = (int(x) for x in text.split("x"))
    return width, height


def _size_text(size: tuple[int, int]) -> str:
    """(160, 128) -> '160x128'."""
    return f"{size[0]}x{size[1]}"


def _sequences(text: str) -> tuple[tuple[int, float, int], ...]:
    """'8x45x10,5x72x3' -> ((8, 45, 10), (5, 72, 3)); views x step x count; '' -> none."""
    sets = []
    for part in filter(None, text.split(",")):
        views, step, count = part.split("x")
        sets.append((int(views), float(step), int(count)))
    return tuple(sets)


def parse_args(argv: Sequence[str] | None) -> BenchmarkConfig:
    default = BenchmarkConfig()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=default.out, help="Folder of the set and results.")
    parser.add_argument("--pairs", type=int, default=default.pairs, help="Pair scenes in all.")
    parser.add_argument("--ranges", type=_ranges, default=default.ranges,
                        help="Angle ranges MIN-MAX (deg), comma-separated.")
    parser.add_argument("--sequences", type=_sequences, default=default.sequences,
                        help="Turntable sets VIEWSxSTEPxCOUNT, comma-separated ('' for none).")
    parser.add_argument("--sensor-sequences", type=_sequences, default=default.sensor_sequences,
                        help="The same turntable sets seen with a depth sensor's noise and holes "
                             "and normals from the depth, VIEWSxSTEPxCOUNT (default none).")
    parser.add_argument("--sensor-large-sequences", type=_sequences,
                        default=default.sensor_large_sequences,
                        help="Sensor sets rendered at --large-size instead, "
                             "VIEWSxSTEPxCOUNT (default none).")
    parser.add_argument("--large-sequences", type=_sequences, default=default.large_sequences,
                        help="Turntable sets rendered at --large-size, VIEWSxSTEPxCOUNT "
                             "(default none): the time of full-size sequences.")
    # --sensor-large-size: its name before the clean large sets shared it.
    parser.add_argument("--large-size", "--sensor-large-size", type=_size, default=default.large_size,
                        help="Image size of the large sets, WIDTHxHEIGHT (default 640x480).")
    parser.add_argument("--size", type=_size, default=default.size, help="Image size WIDTHxHEIGHT.")
    parser.add_argument("--seed", type=int, default=default.seed)
    parser.add_argument("--workers", type=int, default=default.workers, help="Rendering processes.")
    parser.add_argument("--weights", type=Path, default=None)
    parser.add_argument("--methods", type=lambda s: tuple(s.split(",")), default=None,
                        help=f"Comma-separated, default all: {', '.join(METHOD_NAMES)}.")
    args = parser.parse_args(argv)
    return BenchmarkConfig(
        out=args.out, pairs=args.pairs, ranges=args.ranges, sequences=args.sequences,
        sensor_sequences=args.sensor_sequences, size=args.size,
        sensor_large_sequences=args.sensor_large_sequences, large_size=args.large_size,
        large_sequences=args.large_sequences, seed=args.seed, workers=args.workers,
        weights=args.weights, methods=args.methods)


def _print_progress(stage: str, done: int, total: int, status: str) -> None:
    """Progress lines on stderr, about every tenth of a stage."""
    if done == total or done % max(1, total // 10) == 0:
        print(f"{stage}: {done}/{total} {status}", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    config = parse_args(argv)
    try:
        result = run_benchmark(config, _print_progress)
        markdown = write_results(config, result)
    except ScanalignError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(markdown)
    for warning in result.pairs.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(f"pairs {result.seconds_pairs:.0f} s, sequences {result.seconds_sequences:.0f} s; "
          f"results in {config.out / 'results.md'}, {config.out / 'results.json'}, "
          f"{config.out / 'recall.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
