"""The root app: wires the commands, nothing else."""

from __future__ import annotations

import sys

import typer
import typer.rich_utils
from typer.core import TyperGroup

from scanalign import __version__
from scanalign.cli import align, info, synth, train
from scanalign.cli import eval as eval_cmd
from scanalign.cli.common import LOG_WIDTH, err_console, print_error, writes_to_log
from scanalign.cli.entry import EXIT_INTERRUPTED


class ScanalignGroup(TyperGroup):
    """The root command, whose help piped to a pager or a file is laid out as wide as the
    logs, whose usage errors (a missing argument, a value of the wrong type) are one
    line, as every other error is (Typer's are a box of five or more), and whose Ctrl-C
    while the arguments are read is "interrupted" too."""

    def main(self, *args, standalone_mode: bool = True, **kwargs):
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        _help_as_wide_as_logs()
        try:
            code = super().main(*args, standalone_mode=False, **kwargs)
        except typer.Abort:
            print_error("aborted")
            sys.exit(1)
        except Exception as err:
            # Click's exceptions, by name: Typer ships its own copy of click (0.2x) or
            # uses click itself (0.1x).
            kinds = {kind.__name__ for kind in type(err).__mro__}
            if "ClickException" not in kinds:
                raise
            if "NoArgsIsHelpError" not in kinds:   # that one has shown the help
                context = getattr(err, "ctx", None)
                command = context.command_path if context is not None else "scanalign"
                print_error(f"{err.format_message()} (see {command} --help)")
            sys.exit(err.exit_code)
        # Not standalone, Typer returns an exit's code; the commands return nothing.
        if code == EXIT_INTERRUPTED:   # a Ctrl-C Typer caught before a command ran
            err_console.print("interrupted", highlight=False)
        sys.exit(code if isinstance(code, int) else 0)


def _help_as_wide_as_logs() -> None:
    """Typer lays out --help (stdout) and usage errors (stderr) at one width, 80 columns
    off a terminal, which cut option names to "--no-determini...". Its help console alone
    is widened where stdout is a file or a pipe (and $TERMINAL_WIDTH is not set): an error
    box on the terminal keeps the terminal's width. Typer has no setting for one of the
    two, so its console maker is wrapped (left as it is if a later Typer renames it)."""
    make = getattr(typer.rich_utils, "_get_rich_console", None)
    if make is None or typer.rich_utils.MAX_WIDTH is not None or getattr(make, "widened", False):
        return

    def console(stderr: bool = False):
        made = make(stderr)
        if not stderr and writes_to_log():
            made.width = LOG_WIDTH
        return made

    console.widened = True
    typer.rich_utils._get_rich_console = console


app = typer.Typer(
    name="scanalign",
    cls=ScanalignGroup,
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
