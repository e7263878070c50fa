"""`scanalign info PATH`: what a view folder, sequence, pair scene, dataset or weights
file holds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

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
from scanalign.errors import InputError

if TYPE_CHECKING:
    from scanalign.io.describe import PathSummary


@handle_errors
def info_command(
    path: Annotated[Path, typer.Argument(
        help="A sequence, pair scene or dataset folder, an RGB-D recording, or a "
             ".safetensors weights file.")],
    depth_scale: Annotated[float | None, typer.Option(
        help="RGB-D recordings: raw depth units per metre (default 1000, millimetres).")] = None,
    depth_range: DepthRangeOption = None,
    remove_plane: RemovePlaneOption = False,
) -> None:
    """Describe views, resolution, valid pixels, depth range, where the normals come from
    and what ground truth is there; with --depth-range / --remove-plane, of what align
    would keep of each view."""
    isolation = parse_isolation(depth_range, remove_plane)
    if path.is_file() and path.suffix == ".safetensors":
        if depth_scale is not None or isolation.active:
            raise InputError(f"{path}: --depth-scale, --depth-range and --remove-plane apply to "
                             "scans, and this is a weights file")
        _print_weights(path)
        return
    if path.is_file():
        raise InputError(f"{path}: is a file; info reads a sequence, pair scene, dataset or "
                         "recording folder, or a .safetensors weights file")
    # Open3D comes with it (1.6 s): loaded when info describes scans, not at every command's start.
    from scanalign.io.describe import describe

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


def _print_weights(path: Path) -> None:
    """A weights file: loaded as `align` loads it (all its checks), then what it says of
    itself: network resolution, training step, validation, size and sha256."""
    from scanalign.net.weights import load_weights, read_metadata, weights_sha256

    model = load_weights(path)
    metadata = read_metadata(path)
    parameters = sum(p.numel() for p in model.parameters())
    console.print(f"[bold]{path}[/]: Flow2PoseNet weights", highlight=False)
    console.print(f"  network resolution: {metadata.get('size', 'not recorded')}, "
                  f"training step: {metadata.get('step', 'not recorded')}, "
                  f"parameters: {parameters:,}", highlight=False)
    if "validation" in metadata:
        try:
            validation = json.loads(metadata["validation"])
        except json.JSONDecodeError:
            raise InputError(f"{path}: its validation metadata is not JSON") from None
        validation = validation if isinstance(validation, dict) else {}
        shown = ", ".join(f"{key} {validation[key]:g}" for key in
                          ("epe", "ae_3step", "rot_3step", "ae_procrustes", "rot_procrustes")
                          if isinstance(validation.get(key), (int, float)))
        console.print(f"  validation on its training run's test split: {shown}", highlight=False)
    console.print(f"  sha256: {weights_sha256(path)}", highlight=False)


def _yes(flag: bool) -> str:
    return "[green]yes[/]" if flag else "no"


def _print_dataset(summary: PathSummary) -> None:
    """Each split's scenes and the settings its manifest records; warnings for a split
    rendered only in part, a dataset without scenes or without a manifest."""
    from scanalign.io.dataset import MANIFEST, recorded_count

    splits = summary.manifest.get("splits", {})  # read by `describe`
    for split, count in summary.scene_counts.items():
        entry = splits.get(split, {})
        if not count and not entry:
            continue
        asked = recorded_count(entry)
        scenes = f"{count} of {asked}" if asked is not None and asked != count else str(count)
        console.print(f"  {split}: {scenes} pair scenes{_split_settings(entry)}", highlight=False)
        if asked is not None and count < asked:
            warn(f"{summary.path / split}: {count} of the {asked} scenes its manifest records are "
                 "rendered (a synth interrupted, or still running; an interrupted one continues "
                 "with --resume)", console)
    if "generator" in summary.manifest:
        console.print(f"  generator: {summary.manifest['generator']} version "
                      f"{summary.manifest.get('generator_version', '?')}", highlight=False)
    if summary.shown_scene is not None:
        console.print(f"  the views below are the first scene's, {summary.shown_scene} "
                      "(the other scenes are not read)",
                      highlight=False, soft_wrap=True)
    if not any(summary.scene_counts.values()):
        warn(f"{summary.path}: holds no pair scenes; train needs scenes in train/", console)
    if not summary.manifest:
        warn(f"{summary.path / MANIFEST}: missing, so what rendered the scenes is not known", console)


def _split_settings(entry: dict) -> str:
    """', light mixed, 160x128, 10-100 deg, seed 7' of a split's manifest entry ('' when
    it records none of them)."""
    parts = []
    if "light" in entry:
        parts.append(f"light {entry['light']}")
    if isinstance(entry.get("size"), list) and len(entry["size"]) == 2:
        parts.append("{}x{}".format(*entry["size"]))
    if isinstance(entry.get("angle_range_deg"), list) and len(entry["angle_range_deg"]) == 2:
        parts.append("{:g}-{:g} deg apart".format(*entry["angle_range_deg"]))
    if "seed" in entry:
        parts.append(f"seed {entry['seed']}")
    return f" ({', '.join(parts)})" if parts else ""


def _print_views(summary: PathSummary) -> None:
    first = summary.views[0]
    from scanalign.io.describe import depth_span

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
    if summary.kind in ("sequence", "rgbd"):  # pair scenes are for training, not aligned
        problems += [f"{_view_name(summary, v.view_id)}: only {v.valid_pixels} valid depth pixels, "
                     f"align needs at least {least}" for v in summary.views if v.valid_pixels < least]
    if summary.kind == "sequence" and len(summary.views) < 2:
        problems.insert(0, f"{summary.path}: holds {len(summary.views)} view(s), align needs at least 2")
    if summary.mesh_problem is not None:
        problems.append(f"{summary.mesh_problem}; eval --gt would refuse it")
    for problem in problems:
        warn(problem, console)


def _view_name(summary: PathSummary, view_id: int) -> str:
    """A sequence view's depth file, or a recording's view by its number (its frames'
    file names are the recording's own)."""
    if summary.kind == "sequence":
        return str(summary.path / f"depth{view_id}.png")
    return f"{summary.path}: view {view_id}"
