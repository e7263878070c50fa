"""`scanalign eval PATH --gt`: flow and pose errors of every method against ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from scanalign.cli.common import (
    POSE_HYPOTHESES,
    DepthRangeOption,
    JointOption,
    LoopOption,
    PoseChoice,
    PoseOption,
    ProgressCallback,
    RemovePlaneOption,
    SkipEdgesOption,
    ThreadsOption,
    TurntableOption,
    check_depth_scale,
    console,
    handle_errors,
    make_progress,
    parse_isolation,
    print_table,
    use_threads,
    warn,
)
from scanalign.errors import InputError


@handle_errors
def eval_command(
    path: Annotated[Path, typer.Argument(
        help="A pair dataset (train/ test/ of pair scenes), one pair scene, a sequence, or an "
             "RGB-D recording with a trajectory .log.")],
    gt: Annotated[bool, typer.Option("--gt", help="Compare with the ground truth (R, t in the "
                                     "data JSONs, flows, a recording's .log); required.")] = False,
    split: Annotated[str, typer.Option(help="Split of a dataset to evaluate.")] = "test",
    methods: Annotated[str | None, typer.Option(
        help="Comma-separated pose methods (pairs; default all): net-1step, net-3step, "
             "net-procrustes, net-refined, each +icp, net-3step-flipavg, net-procrustes-flipavg "
             "(averaged over the four image flips), scanalign, fpfh-ransac+icp, icp, sift-ransac, "
             "sift-ransac+icp.")] = None,
    weights: Annotated[Path | None, typer.Option(
        help="Flow2PoseNet weights (default $SCANALIGN_WEIGHTS or the shipped ones); the "
             "refined pose's passes as in `align --weights`.")] = None,
    limit: Annotated[int | None, typer.Option(help="Evaluate the first N pairs only.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of every RANSAC and of mesh sampling.")] = 0,
    json_path: Annotated[Path | None, typer.Option(
        "--json", help="Write every figure, the software versions and the seed here.")] = None,
    markdown: Annotated[Path | None, typer.Option(help="Write the tables as markdown here.")] = None,
    plot: Annotated[Path | None, typer.Option(
        help="Write a PNG of recall against the rotation threshold here.")] = None,
    depth_scale: Annotated[float | None, typer.Option(
        help="RGB-D recordings: raw depth units per metre (default 1000, millimetres).")] = None,
    threads: ThreadsOption = 0,
    poses: Annotated[Path | None, typer.Option(
        help="Score this poses report (align --poses) of the sequence instead of aligning it "
             "again.")] = None,
    pose: PoseOption = PoseChoice.best,
    loop: LoopOption = None,
    skip_edges: SkipEdgesOption = False,
    turntable: TurntableOption = True,
    joint: JointOption = True,
    depth_range: DepthRangeOption = None,
    remove_plane: RemovePlaneOption = False,
) -> None:
    """Measure scanalign and its peers against ground truth: EPE (visible / occluded), AE,
    RRE, recall per light mode and step size for pairs; ATE, loop drift and distance to the
    mesh for a sequence (an RGB-D recording: against its trajectory, no mesh), aligned with
    align's options --pose, --loop, --skip-edges, --turntable, --joint (sequences only)."""
    if not gt:
        raise InputError("eval compares with the ground truth: pass --gt")
    if not path.exists():
        raise InputError(f"{path}: does not exist")
    # torch and Open3D come with these (4 s): after the checks that need neither.
    from scanalign.evaluate.run import evaluate_path, tables, write_outputs
    from scanalign.evaluate.sequences import AlignChoice
    from scanalign.io.outputs import check_output_paths, check_suffixes, input_files

    depth_scale = check_depth_scale(path, depth_scale)
    isolation = parse_isolation(depth_range, remove_plane)
    use_threads(threads)
    check_suffixes({"JSON": (json_path, ".json"), "markdown": (markdown, ".md"), "plot": (plot, ".png")})
    check_output_paths([json_path, markdown, plot], input_files(path) + ([poses] if poses else []))
    names = [m.strip() for m in methods.split(",") if m.strip()] if methods is not None else None
    if names == []:
        raise InputError(f"--methods {methods!r}: names no method (leave it out for all of them)")
    with make_progress() as progress:
        evaluation = evaluate_path(path, split, names, weights, limit, seed,
                                   ProgressCallback(progress), depth_scale, poses,
                                   AlignChoice(POSE_HYPOTHESES[pose], loop, skip_edges, turntable, joint),
                                   isolation)
    for table in tables(evaluation):
        print_table(table.title, table.columns, table.rows, table.note)
    for warning in evaluation.warnings:
        warn(warning)
    write_outputs(evaluation, seed, json_path, markdown, plot)
    for label, target in (("JSON", json_path), ("markdown", markdown), ("plot", plot)):
        if target is not None:
            console.print(f"{label}: {target}")
