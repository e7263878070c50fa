"""`scanalign synth`: render pair datasets (or a turntable sequence) of procedural objects."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from scanalign.cli.common import ProgressCallback, console, handle_errors, make_progress
from scanalign.errors import InputError

PAIR_OPTIONS = ("count", "workers", "shard", "resume", "min_angle", "max_angle", "turntable",
                "extra_objects")
"""Parameters of pair datasets that a --sequence does not use."""
SEQUENCE_OPTIONS = ("step", "object_name")
"""Parameters of --sequence that a pair dataset does not use."""


def parse_size(size: str) -> tuple[int, int]:
    """'160x128' -> (160, 128)."""
    try:
        width, height = (int(x) for x in size.lower().split("x"))
    except ValueError:
        raise InputError(f"bad size '{size}': expected WIDTHxHEIGHT, e.g. 160x128") from None
    if width < 8 or height < 8 or width > 8192 or height > 8192:
        raise InputError(f"bad size '{size}': width and height must be 8 .. 8192")
    return width, height


@handle_errors
def synth_command(
    ctx: typer.Context,
    out: Annotated[Path, typer.Argument(
        help="Dataset folder (gets <split>/00000 ...), or with --sequence the sequence folder.")],
    split: Annotated[str | None, typer.Option(
        help="train or test (disjoint objects); default train, test for --sequence.")] = None,
    count: Annotated[int, typer.Option(help="Pair scenes in the split.")] = 1000,
    light: Annotated[str, typer.Option(help="consistent, inconsistent or mixed.")] = "consistent",
    size: Annotated[str, typer.Option(help="Image size WIDTHxHEIGHT.")] = "160x128",
    seed: Annotated[int, typer.Option(help="Seed of the whole split.")] = 0,
    workers: Annotated[int, typer.Option(help="Rendering processes.")] = 2,
    shard: Annotated[str, typer.Option(help="Render block I of N (0-based), e.g. 0/4.")] = "0/1",
    resume: Annotated[bool, typer.Option(help="Skip scenes that are already complete.")] = False,
    min_angle: Annotated[float, typer.Option(help="Smallest rotation between views, deg.")] = 10.0,
    max_angle: Annotated[float, typer.Option(help="Largest rotation between views, deg.")] = 60.0,
    turntable: Annotated[float, typer.Option(
        help="Probability that the rotation axis is vertical (else random).")] = 0.5,
    meshes: Annotated[Path | None, typer.Option(help="Folder of extra meshes (any trimesh format).")] = None,
    library: Annotated[bool, typer.Option(help="Use the procedural object library.")] = True,
    extra_objects: Annotated[int, typer.Option(
        help="Train split: this many more library objects per family (9 families), "
             "never any of the test objects.")] = 0,
    depth_noise: Annotated[float, typer.Option(help="Range noise std at 1 m (m), grows with range^2.")] = 0.0,
    grazing: Annotated[float, typer.Option(help="Drop depth beyond this incidence angle (deg).")] = 90.0,
    dropout: Annotated[float, typer.Option(help="Fraction of depth pixels lost in holes.")] = 0.0,
    sensor_fraction: Annotated[float, typer.Option(
        help="Pair datasets: the fraction of scenes that get the sensor faults above "
             "(chosen by the seed); the others are exact.")] = 1.0,
    sequence: Annotated[int | None, typer.Option(
        help="Render one turntable sequence of this many views into OUT instead.")] = None,
    step: Annotated[float, typer.Option(help="Turntable step between views, deg.")] = 45.0,
    object_name: Annotated[str | None, typer.Option(
        "--object", help="Object of the sequence (default: chosen by the seed).")] = None,
) -> None:
    """Render pair scenes with exact depth, normals and flows (the README's Input format), or with
    --sequence a turntable sequence with ground-truth poses and the object's mesh."""
    from scanalign.synth.dataset import parse_shard, render_dataset, split_objects
    from scanalign.synth.render import Realism
    from scanalign.synth.sampling import PairOptions
    from scanalign.synth.sequence import choose_object, render_sequence

    width, height = parse_size(size)
    realism = _realism(Realism, depth_noise, grazing, dropout)
    # By the source's name: typer ships its own copy of click, whose enum is not click's.
    given = [name for name in ctx.params
             if ctx.get_parameter_source(name).name not in ("DEFAULT", "DEFAULT_MAP")]
    pair_options = [name for name in PAIR_OPTIONS if name in given]
    sequence_options = [name for name in SEQUENCE_OPTIONS if name in given]
    if sequence is not None:
        if sensor_fraction != 1.0:
            raise InputError("--sensor-fraction is for pair datasets: every view of a "
                             "--sequence gets the sensor faults")
        _refuse_unused(ctx, pair_options, "pair datasets, not --sequence")
        spec = choose_object(split_objects(split or "test", meshes, library), object_name, seed)
        with make_progress() as progress:
            render_sequence(out, sequence, step, spec, light, (width, height), seed, realism,
                            ProgressCallback(progress))
        console.print(f"rendered {sequence} views of {spec.name} into {out}")
        return
    _refuse_unused(ctx, sequence_options, "--sequence")
    split = split or "train"
    options = PairOptions(width=width, height=height, min_angle=min_angle, max_angle=max_angle,
                          turntable=turntable, light=light)
    with make_progress() as progress:
        rendered = render_dataset(out, split, count, options, seed, workers, parse_shard(shard),
                                  resume, meshes, library, realism, ProgressCallback(progress),
                                  extra_objects, sensor_fraction)
    console.print(f"rendered {rendered} scenes into {out / split}")


def _refuse_unused(ctx: typer.Context, given: list[str], what: str) -> None:
    """InputError naming (as typed on the command line) the first option given that this
    kind of render does not use: silently ignored, it would pass for applied."""
    if given:
        option = next(param.opts[0] for param in ctx.command.params if param.name == given[0])
        raise InputError(f"{option} is for {what}")


def _realism(cls, depth_noise: float, grazing: float, dropout: float):
    # Written as "within range" so that NaN, which fails every comparison, is refused too.
    if not (0 <= depth_noise < math.inf) or not 0 < grazing <= 90 or not 0 <= dropout < 1:
        raise InputError("need --depth-noise >= 0, 0 < --grazing <= 90, 0 <= --dropout < 1")
    return cls(depth_noise=depth_noise, grazing_deg=grazing, dropout=dropout)
