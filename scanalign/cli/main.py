"""The root app: wires the commands, nothing else."""

from __future__ import annotations

import sys

import typer
import typer.rich_utils
from rich.markup import escape

from scanalign import __version__
from scanalign.cli import align, info, synth, train
from scanalign.cli import eval as eval_cmd
from scanalign.cli.common import LOG_WIDTH, err_console, writes_to_log


class ScanalignApp(typer.Typer):
    """The app, whose help piped to a pager or a file is laid out as wide as the logs, and
    whose usage errors (a missing argument, a value of the wrong type) are one line, as
    every other error is: Typer's are a box of five or more."""

    def __call__(self, *args, **kwargs):
        _help_as_wide_as_logs()
        try:
            code = super().__call__(*args, standalone_mode=False, **kwargs)
        except typer.Abort:
            sys.exit(1)
        except Exception as err:
            # Click's exceptions, by name: Typer ships its own copy of click (0.2x) or
            # uses click itself (0.1x).
            kinds = {kind.__name__ for kind in type(err).__mro__}
            if "ClickException" not in kinds:
                raise
            if "NoArgsIsHelpError" in kinds:
                typer.rich_utils.rich_format_error(err)   # the help, as Typer shows it
            else:
                context = getattr(err, "ctx", None)
                command = context.command_path if context is not None else "scanalign"
                err_console.print(f"[bold red]error:[/] {escape(err.format_message())} "
                                  f"(see {escape(command)} --help)", highlight=False, soft_wrap=True,
                                  emoji=False)
            sys.exit(err.exit_code)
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


app = ScanalignApp(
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
