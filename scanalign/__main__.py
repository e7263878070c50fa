"""`python -m scanalign` (used by `torchrun -m scanalign train`)."""

from scanalign.cli.main import app

app()
