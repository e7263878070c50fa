"""`scanalign train`: render the training data if needed, then train Flow2PoseNet."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from scanalign.cli.common import ProgressCallback, console, handle_errors, make_progress
from scanalign.cli.synth import parse_size

DEFAULT_DATA = Path("data/flow2pose")
DEFAULT_RUN = Path("runs/flow2pose")
# What `--render` makes when the dataset is missing (the shipped weights' data).
RENDER_TRAIN_PAIRS = 12000
RENDER_TEST_PAIRS = 400
RENDER_ANGLES = (10.0, 100.0)
DEVICES = ("auto", "cpu", "cuda")


@handle_errors
def train_command(
    data: Annotated[Path, typer.Option(help="Dataset folder with train/ (and test/ for validation).")]
    = DEFAULT_DATA,
    out: Annotated[Path, typer.Option(help="Run folder: checkpoints, weights, metrics.jsonl.")]
    = DEFAULT_RUN,
    render: Annotated[bool, typer.Option(help="Render the dataset first when it is missing.")] = True,
    steps: Annotated[int, typer.Option(help="Optimizer steps.")] = 4500,
    batch_size: Annotated[int, typer.Option(help="Pairs per step (per process).")] = 8,
    size: Annotated[str, typer.Option(help="Network resolution WIDTHxHEIGHT.")] = "160x128",
    lr: Annotated[float, typer.Option(help="Peak learning rate (AdamW, cosine decay).")] = 3e-4,
    seed: Annotated[int, typer.Option(help="Seed of initialisation and data order.")] = 0,
    val_every: Annotated[int, typer.Option(help="Validate on test/ every N steps.")] = 500,
    val_pairs: Annotated[int, typer.Option(help="Test pairs used for validation.")] = 160,
    train_pairs: Annotated[int | None, typer.Option(help="Use only the first N training pairs.")]
    = None,
    checkpoint_minutes: Annotated[float, typer.Option(help="Minutes between checkpoints.")] = 5.0,
    workers: Annotated[int, typer.Option(help="Data loading processes.")] = 1,
    threads: Annotated[int, typer.Option(help="Torch threads (0: torch's default).")] = 0,
    device: Annotated[str, typer.Option(help="auto, cpu or cuda.")] = "auto",
    resume: Annotated[bool, typer.Option(help="Continue the run in --out exactly.")] = False,
    init: Annotated[Path | None, typer.Option(
        help="Start from these weights (.safetensors of the same architecture) instead of "
             "a random initialisation: fine-tuning, with a fresh optimizer and schedule.")] = None,
    curriculum_start: Annotated[float, typer.Option(
        help="Curriculum: train first on pairs at most this many degrees apart, widening to "
             "all pairs over --curriculum-fraction of the steps; 0 turns it off.")] = 30.0,
    curriculum_fraction: Annotated[float, typer.Option(
        help="Share of the steps over which the curriculum widens.")] = 0.5,
    detach_fraction: Annotated[float, typer.Option(
        help="Share of the first steps in which the pose losses do not reach the flow.")] = 0.5,
    freeze_flow: Annotated[bool, typer.Option(
        help="Train the pose heads only: INV-Net keeps the weights of --init.")] = False,
    reprojected_fraction: Annotated[float, typer.Option(
        help="Share of the training samples shown as reprojected pairs: view 1 rendered into "
             "camera 0 at a pose off by a small random residual, the input of the refined "
             "pose's passes.")] = 0.0,
) -> None:
    """Train INV-Net and the pose heads (launch with torchrun for several processes)."""
    from scanalign.errors import InputError
    from scanalign.net.config import InvNetConfig
    from scanalign.train.loop import TrainConfig, train

    if steps <= 0 or batch_size <= 0:
        raise InputError("--steps and --batch-size must be positive")
    # Written as "within range" so that NaN, which fails every comparison, is refused too.
    if (not 0 <= curriculum_start < math.inf or not 0 <= curriculum_fraction <= 1
            or not 0 <= detach_fraction <= 1):
        raise InputError("--curriculum-start must be >= 0, the fractions in [0, 1]")
    if not 0 <= reprojected_fraction <= 1:
        raise InputError(f"--reprojected-fraction {reprojected_fraction}: must be in [0, 1]")
    _check_options(lr=lr, val_every=val_every, val_pairs=val_pairs, train_pairs=train_pairs,
                   checkpoint_minutes=checkpoint_minutes, workers=workers, threads=threads,
                   device=device, out=out)
    width, height = parse_size(size)
    stride = InvNetConfig().stride
    if min(width, height) < stride:
        raise InputError(f"--size {size}: the network needs at least {stride} pixels each way "
                         f"(its coarsest level is 1/{stride} of the image)")
    _check_run_folder(out, data)
    if not (data / "train").is_dir():
        _check_renderable(data, render)
        console.print(f"{data}: no dataset there; rendering the default one: "
                      f"{RENDER_TRAIN_PAIRS} training and {RENDER_TEST_PAIRS} test pairs at {width}x{height}")
        _render_default_dataset(data, width, height, seed)
    elif partial := _partial_split(data):
        if not render:
            raise InputError(f"{partial}; finish it with synth --resume (or drop --no-render, for "
                             "the default dataset)")
        console.print(f"{partial}; rendering the rest of the default dataset", highlight=False)
        _render_default_dataset(data, width, height, seed)
    cfg = TrainConfig(data=data, out=out, size=(width, height), batch_size=batch_size, steps=steps,
                      lr=lr, seed=seed, val_every=val_every, val_pairs=val_pairs,
                      train_pairs=train_pairs,
                      checkpoint_minutes=checkpoint_minutes, workers=workers, threads=threads,
                      resume=resume, init=init, device=device,
                      curriculum_start_deg=curriculum_start or None,
                      curriculum_fraction=curriculum_fraction, detach_fraction=detach_fraction,
                      freeze_flow=freeze_flow, reprojected_fraction=reprojected_fraction)
    with make_progress() as progress:
        run = train(cfg, ProgressCallback(progress))
    if (run / "best.safetensors").is_file():
        weights = f"{run / 'best.safetensors'} and {run / 'last.safetensors'}"
    else:  # nothing validated chose a best
        weights = f"{run / 'last.safetensors'} (no test split: no validation, no best.safetensors)"
    console.print(f"trained {steps} steps; weights in {weights}, metrics in {run / 'metrics.jsonl'}")


def _check_options(*, lr: float, val_every: int, val_pairs: int, train_pairs: int | None,
                   checkpoint_minutes: float, workers: int, threads: int, device: str,
                   out: Path) -> None:
    """InputError for the first option value training cannot use."""
    import torch

    from scanalign.errors import InputError

    if not (math.isfinite(lr) and lr > 0):
        raise InputError(f"--lr {lr}: must be a positive number")
    for option, value in (("--val-every", val_every), ("--val-pairs", val_pairs),
                          ("--train-pairs", train_pairs)):
        if value is not None and value < 1:
            raise InputError(f"{option} {value}: must be at least 1")
    if not (math.isfinite(checkpoint_minutes) and checkpoint_minutes >= 0):
        raise InputError(f"--checkpoint-minutes {checkpoint_minutes}: must be 0 (every step) or more")
    for option, value in (("--workers", workers), ("--threads", threads)):
        if value < 0:
            raise InputError(f"{option} {value}: must be 0 or more")
    if device not in DEVICES:
        raise InputError(f"--device {device}: expected one of {', '.join(DEVICES)} (torchrun "
                         "gives each process its GPU)")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError(f"--device {device}: this torch build sees no CUDA device")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is a file, not a run folder")


def _check_run_folder(out: Path, data: Path) -> None:
    """InputError when the run folder is the dataset or inside it: checkpoints and logs
    would be written among the scenes."""
    from scanalign.errors import InputError

    run, dataset = out.resolve(), data.resolve()
    if run == dataset or dataset in run.parents:
        raise InputError(f"--out {out}: inside the dataset {data}; give the run a folder of its own")


def _partial_split(data: Path) -> str:
    """'DATA/train: 10 of the 400 scenes its dataset.json records are rendered' for the
    first split an interrupted synth left short ('' for none, or no manifest)."""
    from scanalign.io.dataset import MANIFEST, SPLITS, list_scenes, manifest_splits, recorded_count

    splits = manifest_splits(data)
    for split in SPLITS:
        recorded = recorded_count(splits.get(split, {}))
        present = len(list_scenes(data, split))
        if recorded is not None and present < recorded:
            return (f"{data / split}: {present} of the {recorded} scenes its {MANIFEST} records are "
                    "rendered (an interrupted synth)")
    return ""


def _check_renderable(data: Path, render: bool) -> None:
    """InputError when `data` has no train/ split and the default dataset cannot (or
    may not) be rendered into it, saying what the folder is instead."""
    from scanalign.errors import InputError
    from scanalign.io.dataset import MANIFEST, SPLITS

    if data.exists() and not data.is_dir():
        raise InputError(f"{data}: is a file, not a dataset folder")
    if data.name in SPLITS and (data.parent / MANIFEST).is_file():
        raise InputError(f"{data}: is a split of a dataset; give --data {data.parent}")
    if (data / MANIFEST).is_file():
        raise InputError(f"{data}: its {MANIFEST} has no train/ split (render it with "
                         f"scanalign synth {data} --split train)")
    if data.is_dir() and any(data.iterdir()):
        raise InputError(f"{data}: holds no train/ split: not a pair dataset of scanalign synth")
    if not render:
        raise InputError(f"{data / 'train'}: no training data (drop --no-render to render the "
                         f"default dataset into {data})")


def _render_default_dataset(data: Path, width: int, height: int, seed: int) -> None:
    from scanalign.synth.dataset import render_dataset
    from scanalign.synth.sampling import PairOptions

    options = PairOptions(width=width, height=height, min_angle=RENDER_ANGLES[0],
                          max_angle=RENDER_ANGLES[1], light="mixed")
    with make_progress() as progress:
        for split, count in (("train", RENDER_TRAIN_PAIRS), ("test", RENDER_TEST_PAIRS)):
            render_dataset(data, split, count, options, seed, workers=2, resume=True,
                           progress=ProgressCallback(progress))
