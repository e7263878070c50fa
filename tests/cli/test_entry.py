"""The command as a user runs it: usage errors as one line, Ctrl-C while it starts up."""

import sys

import pytest

from scanalign.cli import entry
from scanalign.cli.main import app


@pytest.mark.parametrize("argv, message", [
    (["align", "scans"], "Missing option '--output' / '-o'"),
    (["align", "scans", "-o", "x.ply", "--voxel", "abc"], "Invalid value for '--voxel'"),
    (["synth", "out", "--count", "abc"], "Invalid value for '--count'"),
    (["nope"], "No such command 'nope'"),
])
def test_a_usage_error_is_one_line_with_exit_code_2(argv, message, capsys):
    with pytest.raises(SystemExit) as stop:
        app(argv, prog_name="scanalign")
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and message in err
    assert err.rstrip().endswith("--help)")   # where to look next


def test_the_test_runner_meets_the_same_one_line_errors():
    from typer.testing import CliRunner

    result = CliRunner().invoke(app, ["align", "scans"])
    assert result.exit_code == 2
    assert result.output.count("\n") == 1 and "Missing option '--output' / '-o'" in result.output


def test_help_and_version_still_exit_0(capsys):
    for argv in (["--version"], ["align", "--help"]):
        with pytest.raises(SystemExit) as stop:
            app(argv, prog_name="scanalign")
        assert stop.value.code == 0
    assert "scanalign" in capsys.readouterr().out


def test_no_arguments_show_the_help(capsys):
    with pytest.raises(SystemExit) as stop:
        app([], prog_name="scanalign")
    assert stop.value.code == 2
    shown = capsys.readouterr()
    assert "align" in shown.out + shown.err


def test_ctrl_c_while_the_app_is_imported_is_an_interrupt(monkeypatch, capsys):
    class Interrupting:
        """An import of the app that a Ctrl-C stops."""

        def find_spec(self, name, path=None, target=None):
            if name == "scanalign.cli.main":
                raise KeyboardInterrupt
            return None

    monkeypatch.delitem(sys.modules, "scanalign.cli.main")
    monkeypatch.setattr(sys, "meta_path", [Interrupting(), *sys.meta_path])
    with pytest.raises(SystemExit) as stop:
        entry.run()
    assert stop.value.code == 130
    assert capsys.readouterr().err == "interrupted\n"
