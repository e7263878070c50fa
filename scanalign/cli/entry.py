"""The `scanalign` command: the app imported, then run. Importing it takes seconds
(torch, Open3D); a Ctrl-C in that time is an interrupt like any other, not a traceback."""

from __future__ import annotations

import sys

EXIT_INTERRUPTED = 130


def run() -> None:
    try:
        from scanalign.cli.main import app
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(EXIT_INTERRUPTED)
    app()
