"""`scanalign info PATH`: what a view folder, sequence, pair scene or dataset holds."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from scanalign.cli.common import (
    DepthRangeOption,
    RemovePlaneOption,
    check_depth_scale,
    console,
    handle_errors,
    parse_isolation,
    warn,
)
from scanalign.io.describe import PathSummary, depth_span, describe


@handle_errors
def info_command(
    path: Annotated[Path, typer.Argument(
        help="A sequence, pair scene or dataset folder, or an RGB-D recording.")],
    depth_scale: Annotated[float | None, typer.Option(
        help="RGB-D recordings: raw depth units per metre (default 1000, millimetres).")] = None,
    depth_range: DepthRangeOption = None,
    remove_plane: RemovePlaneOption = False,
) -> None:
    """Describe views, resolution, valid pixels, depth range, where the normals come from
    and what ground truth is there; with --depth-range / --remove-plane, of what align
    would keep of each view."""
    isolation = parse_isolation(depth_range, remove_plane)
    summary = describe(path, check_depth_scale(path, depth_scale), isolation)
    console.print(f"[bold]{summary.path}[/]: {summary.kind}")
    if summary.kind == "dataset":
        _print_dataset(summary)
    if summary.views:
        _print_views(summary)
        if isolation.windowed:
            console.print("  depth: distance along each pixel's ray; --depth-range cuts the "
                          "camera z (the depth an RGB-D sensor stores)", highlight=False)
        _print_align_problems(summary)


def _yes(flag: bool) -> str:
    return "[green]yes[/]" if flag else "no"


def _print_dataset(summary: PathSummary) -> None:
    for split, count in summary.scene_counts.items():
        console.print(f"  {split}: {count} pair scenes")
    for key in ("light", "size", "seed", "generator"):
        if key in summary.manifest:
            console.print(f"  {key}: {summary.manifest[key]}")
    if summary.shown_scene is not None:
        console.print(f"  the views below are the first scene's, {summary.shown_scene} "
                      "(the other scenes are not read)",
                      highlight=False, soft_wrap=True)


def _print_views(summary: PathSummary) -> None:
    first = summary.views[0]
    lo, hi = depth_span(summary)
    console.print(f"  views: {len(summary.views)}, resolution {first.width}x{first.height}, "
                  f"depth {lo:.3f} .. {hi:.3f}")
    console.print(f"  ground-truth poses: {_yes(summary.has_ground_truth_poses)}, "
                  f"flow: {_yes(summary.has_flow)}, dense flow: {_yes(summary.has_dense_flow)}, "
                  f"mesh: {_yes(summary.has_mesh)}")
    table = Table("view", "size", "valid pixels", "depth min", "depth max", "normals", "pose")
    for v in summary.views:
        table.add_row(str(v.view_id), f"{v.width}x{v.height}",
                      f"{v.valid_pixels} ({100 * v.valid_pixels / (v.width * v.height):.0f} %)",
                      f"{v.depth_min:.3f}", f"{v.depth_max:.3f}",
                      "file" if v.normals == "file" else "from depth", _yes(v.has_pose))
    console.print(table)
    computed = [v.view_id for v in summary.views if v.normals == "depth"]
    if summary.kind in ("sequence", "pair") and computed:
        console.print(f"  no normal<k>.png for view(s) {', '.join(map(str, computed))}: their normals "
                      "are computed from the depth", highlight=False)


def _print_align_problems(summary: PathSummary) -> None:
    """What would make `align` (or `eval --gt`) refuse the folder, as warnings: info only
    describes it."""
    from scanalign.pipeline import AlignOptions

    least = AlignOptions.min_valid_pixels
    problems = [*summary.notes]
    problems += [f"{summary.path / f'depth{v.view_id}.png'}: only {v.valid_pixels} valid depth "
                 f"pixels, align needs at least {least}" for v in summary.views if v.valid_pixels < least]
    if summary.kind == "sequence" and len(summary.views) < 2:
        problems.insert(0, f"{summary.path}: holds {len(summary.views)} view(s), align needs at least 2")
    if summary.mesh_problem is not None:
        problems.append(f"{summary.mesh_problem}; eval --gt would refuse it")
    for problem in problems:
        warn(problem, console)
