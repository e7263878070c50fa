"""What every command shares: the console, error-to-exit-code mapping, progress bars."""

from __future__ import annotations

import functools
import math
import os
import sys
import textwrap
from collections.abc import Callable, Sequence
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

from scanalign.cli.entry import EXIT_INTERRUPTED
from scanalign.errors import InputError, ScanalignError

LOG_WIDTH = 160
"""Columns of what goes to a file or a pipe (a terminal, or $COLUMNS, sets its own): a log
line is not split mid-value, a table's columns stay in one table."""


def writes_to_log(stderr: bool = False) -> bool:
    """Whether stdout (stderr) goes to a file or a pipe with no $COLUMNS to lay it out."""
    return not (Console(stderr=stderr).is_terminal or "COLUMNS" in os.environ)


def make_console(stderr: bool = False) -> Console:
    """A console that wraps at the terminal's width, and never wraps printed lines when
    writing to a log."""
    if not writes_to_log(stderr):
        return Console(stderr=stderr)
    return Console(stderr=stderr, width=LOG_WIDTH, soft_wrap=True)


console = make_console()
err_console = make_console(stderr=True)

EXIT_BAD_INPUT = 2


def print_error(message: str) -> None:
    """Print one error line to stderr, the message as it is (no markup read into it)."""
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True,
                      emoji=False)


def fail(message: str) -> None:
    """Print one error line to stderr and exit with code 2."""
    print_error(message)
    raise typer.Exit(EXIT_BAD_INPUT)


def warn(message: str, target: Console | None = None) -> None:
    """Print one warning line (to stderr unless `target`), the message as it is: no
    markup or emoji codes read into a path or a value such as 'a:100:b'."""
    (target or err_console).print(f"[yellow]warning:[/] {escape(message)}", highlight=False,
                                  soft_wrap=True, emoji=False)


def handle_errors(command: Callable) -> Callable:
    """Turn domain errors (bad input) into a one-line message and exit code 2."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except ScanalignError as err:
            fail(str(err))
        except KeyboardInterrupt as err:
            err_console.print(escape(str(err) or "interrupted"), highlight=False, soft_wrap=True,
                              emoji=False)
            sys.exit(EXIT_INTERRUPTED)

    return wrapper


class StageProgress(Progress):
    """A Progress that shows itself from its first task on: a command that fails before
    any work prints its one error line and nothing else (a stopped display with no task
    would leave an empty line)."""

    def start(self) -> None:
        """Deferred to the first add_task."""

    def add_task(self, *args, **kwargs):
        if not self.live.is_started:
            super().start()
        return super().add_task(*args, **kwargs)

    def stop(self) -> None:
        if self.live.is_started:
            super().stop()


def check_depth_scale(scans: Path, depth_scale: float | None) -> float:
    """--depth-scale as given (None: the default), or InputError: not positive, or given
    for a folder that is not an RGB-D recording (a sequence's depth is in its data JSONs'
    units; the option would silently do nothing)."""
    from scanalign.io.rgbd import DEFAULT_DEPTH_SCALE, is_rgbd_recording

    if depth_scale is None:
        return DEFAULT_DEPTH_SCALE
    if not (math.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"--depth-scale {depth_scale}: must be positive (raw depth units per metre)")
    if not is_rgbd_recording(scans):
        raise InputError(f"{scans}: --depth-scale applies to RGB-D recordings (color/, depth/, "
                         "intrinsic JSON), and this is not one")
    return depth_scale


class PoseChoice(str, Enum):
    best = "best"
    three_step = "3step"
    procrustes = "procrustes"
    refined = "refined"
    none = "none"


# best: None, the estimator's default order (register.network.DEFAULT_HYPOTHESES)
POSE_HYPOTHESES = {PoseChoice.best: None, PoseChoice.three_step: ("3step",),
                   PoseChoice.procrustes: ("procrustes",), PoseChoice.refined: ("refined",),
                   PoseChoice.none: ()}
POSE_HELP = ("Network pose(s) that start ICP: best = procrustes, then while each fails 3step, "
             "the turntable step (when the other pairs share one), FPFH + RANSAC, refined "
             "(procrustes re-estimated on reprojected views) and the pose two failed starts "
             "of independent origins agree on; none = classical FPFH + RANSAC only.")
LOOP_HELP = ("Close the loop last -> first (default: when the views go round); --no-loop also "
             "keeps the turntable prior from assuming a full turn.")
SKIP_EDGES_HELP = "Also register k -> k+2."
TURNTABLE_HELP = ("Detect a step common to most pairs (a turntable) and register the pairs that "
                  "disagree with it again from it.")
DETERMINISTIC_HELP = ("Register on one Open3D thread, the pairs on threads of their own: the same "
                      "result every run. --no-deterministic uses Open3D's threads, faster on "
                      "large or noisy scans (noisy 640x480, one run: 9.2 s against 11.5 s), but "
                      "the last bits, and where ICP slides from a wrong start the result, can "
                      "differ between runs.")
JOINT_HELP = ("After the pose graph, refine each view by ICP against all its neighbours at once "
              "(the views within 100 degrees of its view direction).")
THREADS_HELP = ("Threads of the network, and for align the pairs registered at a time (0: one "
                "per core). On a machine where other work holds cores, fewer are faster: a "
                "waiting thread stalls the others. The network's last bits depend on the "
                "thread count, so the same result every run needs the same count.")

DEPTH_RANGE_HELP = ("Keep only what lies NEAR to FAR from the camera (camera z; metres for RGB-D "
                    "recordings, else the depth's units; either may be left out, as in :0.9): "
                    "cuts away the room behind a real scan's object.")
REMOVE_PLANE_HELP = ("Remove the table the object stands on and whatever lies beyond it (flat "
                     "planes with few points beyond them: the floor past the table's edge, then "
                     "the table); with --depth-range, which cuts the walls first.")

# Options `align` and `eval` share (eval applies them to sequences).
PoseOption = Annotated[PoseChoice, typer.Option(help=POSE_HELP)]
LoopOption = Annotated[bool | None, typer.Option("--loop/--no-loop", help=LOOP_HELP)]
SkipEdgesOption = Annotated[bool, typer.Option(help=SKIP_EDGES_HELP)]
TurntableOption = Annotated[bool, typer.Option(help=TURNTABLE_HELP)]
JointOption = Annotated[bool, typer.Option(help=JOINT_HELP)]
DeterministicOption = Annotated[bool, typer.Option(help=DETERMINISTIC_HELP)]
ThreadsOption = Annotated[int, typer.Option(help=THREADS_HELP)]
DepthRangeOption = Annotated[str | None, typer.Option(metavar="NEAR:FAR", help=DEPTH_RANGE_HELP)]
RemovePlaneOption = Annotated[bool, typer.Option(help=REMOVE_PLANE_HELP)]


def parse_isolation(depth_range: str | None, remove_plane: bool):
    """The Isolation of --depth-range NEAR:FAR and --remove-plane, or InputError."""
    from scanalign.isolate import Isolation

    near = far = None
    if depth_range is not None:
        parts = depth_range.split(":")
        try:
            if len(parts) != 2 or not any(p.strip() for p in parts):
                raise ValueError("not NEAR:FAR")
            near, far = (float(p) if p.strip() else None for p in parts)
            return Isolation(near, far, remove_plane)
        except ValueError as err:
            raise InputError(f"--depth-range {depth_range}: {err} (NEAR:FAR in the depth's units, "
                             "e.g. 0.3:0.9 or :0.9)") from None
    return Isolation(remove_plane=remove_plane)


def use_threads(threads: int) -> None:
    """Set torch's threads from --threads (0 keeps torch's default), or InputError; warn
    of more threads than cores, which wait on each other."""
    if threads < 0:
        raise InputError(f"--threads {threads}: must be 0 (one per core) or more")
    cores = os.cpu_count() or 1
    if threads > cores:
        warn(f"--threads {threads}: more than the {cores} cores; the threads will wait on each other")
    if threads:
        import torch

        torch.set_num_threads(threads)


def make_progress() -> Progress:
    """A rich progress bar with count, elapsed and remaining time."""
    return StageProgress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
        console=err_console,
        transient=False,
    )


class ProgressCallback:
    """Adapts library progress callbacks `(stage, done, total, status)` to a rich Progress."""

    def __init__(self, progress: Progress):
        self.progress = progress
        self.tasks: dict[str, int] = {}

    def __call__(self, stage: str, done: int, total: int, status: str = "") -> None:
        if stage not in self.tasks:
            self.tasks[stage] = self.progress.add_task(stage, total=total, status=status)
        self.progress.update(self.tasks[stage], completed=done, total=total, status=status)


CELL_FRAME = 3
"""Characters a column takes beside its text: one space each side and one rule (and
the table's outer rule, 1 more)."""


def print_table(title: str, columns: Sequence[str], rows: Sequence[Sequence[str]],
                note: str = "", target: Console | None = None) -> None:
    """Print a table whose figures never break: when it is wider than the console (a pipe
    is 80 columns), its columns are split over several tables, each led by the first
    column; headers wrap between words, and so does a text cell too long for any table
    (a verdict). Widths are fixed here, not left to rich, whose shrinking can overrun
    the console and crop the last columns."""
    target = target or console
    figures = [i > 0 and all(_is_figure(row[i]) for row in rows) for i in range(len(columns))]
    cells = [max([Text.from_markup(row[i]).cell_len for row in rows], default=0)
             for i in range(len(columns))]
    widths = [max(Text(column).cell_len, cell, 1) for column, cell in zip(columns, cells)]
    if sum(widths) + CELL_FRAME * len(columns) + 1 > target.width:  # headers wrap then
        widths = [max([Text(word).cell_len for word in column.split()] + [cell, 1])
                  for column, cell in zip(columns, cells)]
    # Text wraps where it must: the first column within half the console, any other
    # within what the first leaves.
    widths[0] = min(widths[0], max(target.width // 2 - CELL_FRAME, 1))
    room = max(target.width - 1 - 2 * CELL_FRAME - widths[0], 1)
    widths = [w if i == 0 or figures[i] else min(w, room) for i, w in enumerate(widths)]
    groups: list[list[int]] = [[]]
    used = 1 + widths[0] + CELL_FRAME
    for i in range(1, len(columns)):
        if groups[-1] and used + widths[i] + CELL_FRAME > target.width:
            groups.append([])
            used = 1 + widths[0] + CELL_FRAME
        groups[-1].append(i)
        used += widths[i] + CELL_FRAME
    for k, group in enumerate(groups):
        shown = [0, *group]
        last = k == len(groups) - 1
        table = Table(title=title if k == 0 else f"{title} (continued)", title_justify="left",
                      caption=(note or None) if last else None)
        for i in shown:
            header = "\n".join(textwrap.wrap(columns[i], widths[i], break_on_hyphens=False))
            table.add_column(header or columns[i], justify="right" if figures[i] else "left",
                             width=widths[i], no_wrap=figures[i])
        for row in rows:
            table.add_row(*(row[i] for i in shown))
        target.print(table)


def _is_figure(cell: str) -> bool:
    """A number, a percentage, 'a vs b' or '-': what lines up on the right."""
    words = Text.from_markup(cell).plain.replace("%", " ").replace("/", " ").split()
    return all(word in ("-", "vs") or _parses(word) for word in words)


def _parses(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True
