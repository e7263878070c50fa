"""The CLI's consoles and table printer: figures never break, whatever the console's width."""

import io

from rich.console import Console

from scanalign.cli.common import LOG_WIDTH, make_console, print_table

COLUMNS = ("method", *(f"figure number {k}" for k in range(11)))
ROWS = [("fpfh-ransac+icp", *(f"{1000 * k + 0.12345:.4f}" for k in range(11))),
        ("icp", *("-" for _ in range(11)))]


def _printed(width: int) -> list[str]:
    target = Console(width=width, file=io.StringIO(), color_system=None)
    print_table("poses", COLUMNS, ROWS, "a note under it", target)
    return target.file.getvalue().splitlines()


def test_a_wide_table_is_split_and_no_figure_breaks():
    lines = _printed(80)
    assert all(len(line) <= 80 for line in lines)
    text = "\n".join(lines)
    for cell in ROWS[0]:
        assert cell in text  # each figure whole, on one line
    assert "poses (continued)" in text
    assert sum("fpfh-ransac+icp" in line for line in lines) >= 2  # the first column repeats
    assert text.count("a note under it") == 1


def test_a_table_that_fits_stays_one_with_whole_headers():
    lines = _printed(240)
    text = "\n".join(lines)
    assert "(continued)" not in text and "figure number 10" in text
    assert max(len(line) for line in lines) <= 240


def test_a_long_text_cell_wraps_and_leaves_the_first_column_whole():
    verdict = "ok (the turntable step of 5 pairs and the full turn: " + "waived " * 20 + ")"
    target = Console(width=80, file=io.StringIO(), color_system=None)
    print_table("pairs", ("pair", "fitness", "verdict"), [("10->11", "0.812", verdict)],
                target=target)
    lines = target.file.getvalue().splitlines()
    assert all(len(line) <= 80 for line in lines)
    assert any("10->11" in line for line in lines) and any("0.812" in line for line in lines)
    assert sum("waived" in line for line in lines) > 2  # wrapped over several lines


def test_a_log_file_gets_whole_lines_and_wide_tables(monkeypatch):
    monkeypatch.delenv("COLUMNS", raising=False)
    console = make_console()  # pytest captures stdout: not a terminal
    assert not console.is_terminal and console.width == LOG_WIDTH
    with console.capture() as captured:
        console.print("time: prepare 0.07 s, " * 12)
        print_table("poses", COLUMNS, ROWS, "a note under it", console)
    text = captured.get()
    assert ("time: prepare 0.07 s, " * 12).strip() in text.splitlines()[0]  # one line
    assert "poses (continued)" not in text  # the table in one piece, as wide as a log takes
    # A plain console writes the same to the same capture at 80 columns, wrapped.
    plain = Console()
    with plain.capture() as captured:
        plain.print("time: prepare 0.07 s, " * 12)
    assert captured.get().count("\n") > 1


def test_help_piped_to_a_file_keeps_every_option_name_whole():
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "TERMINAL_WIDTH")}
    help_text = subprocess.run([sys.executable, "-m", "scanalign", "align", "--help"], env=env,
                               capture_output=True, text=True, check=True).stdout
    # At 80 columns the option table cut names such as --no-deterministic to "--no-determini…".
    assert "--no-deterministic" in help_text and "…" not in help_text
