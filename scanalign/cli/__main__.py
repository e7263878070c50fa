"""`python -m scanalign.cli`, the same as `scanalign` and `python -m scanalign`."""

from scanalign.cli.main import app

app()
