"""The root app: wires the commands, nothing else."""

from __future__ import annotations

import typer
import typer.rich_utils

from scanalign import __version__
from scanalign.cli import align, info, synth, train
from scanalign.cli import eval as eval_cmd
from scanalign.cli.common import LOG_WIDTH, writes_to_log

if typer.rich_utils.MAX_WIDTH is None and writes_to_log():
    # --help piped to a pager or a file: laid out as wide as the logs, not cut to 80
    # columns with option names ending in "..." ($TERMINAL_WIDTH still decides).
    typer.rich_utils.MAX_WIDTH = LOG_WIDTH

app = typer.Typer(
    name="scanalign",
    help="Align a turntable sequence of partial RGB-D scans into one fused point cloud.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"scanalign {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """scanalign: pairwise network poses -> ICP -> pose graph -> joint refinement -> fused PLY."""


# One-line summaries for the command list (the docstrings' line breaks would show there).
app.command("info", short_help="Describe views, resolution, valid pixels, depth range, where the "
            "normals come from and what ground truth is there; with --depth-range / --remove-plane, of "
            "what align would keep of each view.")(info.info_command)
app.command("synth", short_help="Render pair datasets, or with --sequence a turntable sequence, "
            "of procedural objects with exact ground truth.")(synth.synth_command)
app.command("train")(train.train_command)
app.command("align")(align.align_command)
app.command("eval", short_help="Measure scanalign and its peers against ground truth: pairs, "
            "sequences, RGB-D recordings with a trajectory.")(eval_cmd.eval_command)
