"""The root app: wires the commands, nothing else."""

from __future__ import annotations

import typer

from scanalign import __version__
from scanalign.cli import align, info, synth, train
from scanalign.cli import eval as eval_cmd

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


app.command("info")(info.info_command)
# One-line summaries for the command list (the docstrings' line breaks would show there).
app.command("synth", short_help="Render pair datasets, or with --sequence a turntable sequence, "
            "of procedural objects with exact ground truth.")(synth.synth_command)
app.command("train")(train.train_command)
app.command("align")(align.align_command)
app.command("eval", short_help="Measure scanalign and its peers against ground truth: pairs, "
            "sequences, RGB-D recordings with a trajectory.")(eval_cmd.eval_command)
