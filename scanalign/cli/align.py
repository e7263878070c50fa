"""`scanalign align SCANS -o cloud.ply`: network poses -> ICP -> pose graph -> joint refinement
-> fused PLY."""

from __future__ import annotations

import math
import time
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from scanalign.cli.common import (
    POSE_HYPOTHESES,
    DepthRangeOption,
    DeterministicOption,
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


class ColorBy(str, Enum):
    intensity = "intensity"
    view = "view"


@handle_errors
def align_command(
    scans: Annotated[Path, typer.Argument(
        help="A sequence folder (README: Input format) or an RGB-D recording.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Fused point cloud (.ply).")],
    pose: PoseOption = PoseChoice.best,
    weights: Annotated[Path | None, typer.Option(help="Network weights (.safetensors); "
                                                 "default: $SCANALIGN_WEIGHTS, else the "
                                                 "shipped weights_train/. The refined pose's "
                                                 "passes: $SCANALIGN_REFINE_WEIGHTS, else "
                                                 "for the shipped weights refine.safetensors "
                                                 "beside them, else these.")] = None,
    loop: LoopOption = None,
    skip_edges: SkipEdgesOption = False,
    turntable: TurntableOption = True,
    joint: JointOption = True,
    deterministic: DeterministicOption = True,
    voxel: Annotated[float | None, typer.Option(help="Fusion voxel size in scene units "
                                                "(default: from the data).")] = None,
    color_by: Annotated[ColorBy, typer.Option(help="Colour of the fused points.")] = ColorBy.intensity,
    mesh: Annotated[Path | None, typer.Option(help="Also write a Poisson mesh (.ply).")] = None,
    poses: Annotated[Path | None, typer.Option(help="Write world-from-view poses and the pair "
                                               "report (.json).")] = None,
    pose_graph: Annotated[Path | None, typer.Option(help="Write the Open3D pose graph (.json).")]
    = None,
    preview: Annotated[Path | None, typer.Option(help="Write a before/after picture (.png).")] = None,
    strict: Annotated[bool, typer.Option(help="Fail unless every view is aligned.")] = False,
    depth_scale: Annotated[float | None, typer.Option(
        help="RGB-D recordings: raw depth units per metre (default 1000, millimetres).")] = None,
    depth_range: DepthRangeOption = None,
    remove_plane: RemovePlaneOption = False,
    threads: ThreadsOption = 0,
) -> None:
    """Align a turntable sequence of partial scans into one fused point cloud."""
    from scanalign.fuse import FuseOptions, MeshOptions
    from scanalign.io.outputs import check_suffixes, input_files
    from scanalign.io.rgbd import is_rgbd_recording
    from scanalign.pipeline import (
        AlignOptions,
        AlignOutputs,
        Provenance,
        align_sequence,
        check_outputs,
        check_views,
        write_outputs,
    )
    from scanalign.register import PAIR_WORKERS, JointOptions
    from scanalign.turntable import TurntableOptions

    if voxel is not None and not (math.isfinite(voxel) and voxel > 0):
        raise InputError(f"--voxel {voxel}: must be positive and finite (a size in scene units)")
    depth_scale = check_depth_scale(scans, depth_scale)
    isolation = parse_isolation(depth_range, remove_plane)
    use_threads(threads)
    outputs = AlignOutputs(cloud=output, mesh=mesh, poses=poses, pose_graph=pose_graph, preview=preview)
    check_suffixes({"cloud": (output, ".ply"), "mesh": (mesh, ".ply"), "poses": (poses, ".json"),
                    "pose graph": (pose_graph, ".json"), "preview": (preview, ".png")})
    check_outputs(outputs, input_files(scans))
    started = time.monotonic()
    views, depth_files, notes = _load(scans, depth_scale, isolation)
    for note in notes:
        warn(note)
    check_views(views, AlignOptions.min_valid_pixels, scans, depth_files, isolation.kept_text())
    estimator, weights_used, refine_used = _estimator(weights, POSE_HYPOTHESES[pose])
    options = AlignOptions(fuse=FuseOptions(voxel=voxel, color_by=color_by.value),
                           mesh=MeshOptions() if mesh is not None else None, loop=loop,
                           skip_edges=skip_edges, strict=strict,
                           turntable=TurntableOptions() if turntable else None,
                           joint=JointOptions() if joint else None,
                           pair_workers=threads or PAIR_WORKERS, deterministic=deterministic)
    with make_progress() as progress:
        result = align_sequence(views, options, estimator, ProgressCallback(progress))
    provenance = Provenance.of(scans, depth_files, pose.value, weights_used, options,
                               depth_scale if is_rgbd_recording(scans) else None, isolation,
                               refine_used, threads)
    write_outputs(result, views, outputs, provenance)
    _summary(result, time.monotonic() - started, outputs)


def _load(scans: Path, depth_scale: float, isolation):
    """(views, the depth file of each view, for messages, the reader's notes), each view
    kept to `isolation`."""
    from scanalign.io.rgbd import read_scans, scan_depth_files

    sequence = read_scans(scans, depth_scale, isolation)
    return sequence.views, scan_depth_files(scans, sequence), sequence.notes


def _estimator(weights: Path | None, methods: tuple[str, ...] | None):
    """(the network's hypotheses per pair (methods None: its default ones), its weights
    file, the refined pose's weights file or None where `methods` has no refined pose),
    or (no hypotheses, None, None) for methods empty: the classical pipeline."""
    if methods == ():
        if weights is not None:
            warn(f"{weights}: not used: --pose none aligns without the network")
        return (lambda view0, view1: []), None, None
    from scanalign.register.network import (
        DEFAULT_HYPOTHESES,
        REFINED,
        NetworkHypotheses,
        NetworkPoseEstimator,
    )

    methods = methods or DEFAULT_HYPOTHESES
    estimator = NetworkPoseEstimator(weights, refine=REFINED in methods)
    return (NetworkHypotheses(estimator, methods), estimator.path,
            estimator.refine_path if REFINED in methods else None)


def _joint_summary(joint) -> str:
    if joint is None:
        return "off"
    return f"largest turn {joint.largest_turn_deg:.2f}°, shift {100 * joint.largest_shift:.2f} %"


def _summary(result, seconds: float, outputs) -> None:
    rows = []
    for p in result.pairs:
        verdict = "[green]ok[/]" if p.verdict == "ok" else f"[red]{p.verdict}[/]"
        if p.pruned:
            verdict += " (pruned)"
        rows.append((f"{p.source}->{p.target}", p.kind, p.method, f"{p.step_deg:.1f}",
                     f"{p.fitness:.3f}", f"{100 * p.rmse_relative:.2f}", verdict))
    print_table("pairs", ("pair", "kind", "method", "step °", "fitness", "rmse %", "verdict"), rows)
    t = result.times
    console.print(f"aligned {len(result.aligned_views)}/{result.n_views} views; loop closed: "
                  f"{'yes' if result.loop_closed else 'no'}; "
                  f"pose-graph correction {result.loop_correction_deg:.2f}°; "
                  f"joint refinement {_joint_summary(result.joint)}; "
                  f"{len(result.cloud.points)} points", soft_wrap=True)
    if result.turntable_step is not None:
        console.print(f"turntable step {result.turntable_step.angle_deg():.1f}°; "
                      f"{len(result.rechecked)} pair(s) tried from it")
    console.print(f"time: prepare {t.prepare:.2f} s, pairwise {t.pairwise:.2f} s, "
                  f"turntable {t.turntable:.2f} s, loop {t.loop:.2f} s, "
                  f"graph {t.graph:.2f} s, joint {t.joint:.2f} s, fuse {t.fuse:.2f} s; "
                  f"total {seconds:.2f} s")
    for warning in result.warnings:
        warn(warning)
    console.print(f"wrote {', '.join(str(p) for p in outputs.paths())}")
