"""`python -m scanalign.cli`, the same as `scanalign` and `python -m scanalign`."""

from scanalign.cli.entry import run

run()
