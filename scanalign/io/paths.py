"""Paths as a person reads them in reports and error messages."""

from __future__ import annotations

from pathlib import Path


def readable(path: Path) -> Path:
    """`path` relative to the working directory when it lies inside it (so reports made
    in a checkout do not carry that machine's absolute path), else as given."""
    path = Path(path)
    try:
        return path.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        return path
