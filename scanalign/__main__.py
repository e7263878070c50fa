"""`python -m scanalign` (used by `torchrun -m scanalign train`)."""

from scanalign.cli.entry import run

run()
