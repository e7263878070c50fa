"""Checks of output paths, made before any heavy work starts."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from scanalign.errors import InputError


def check_output_paths(paths: Sequence[Path | None], inputs: Sequence[Path] = ()) -> None:
    """InputError for an output whose folder is missing or not writable, that is a
    folder, that would overwrite an input file, or that is named twice (None = unused)."""
    given = [Path(p) for p in paths if p is not None]
    resolved_inputs = {Path(p).resolve() for p in inputs}
    for path in given:
        folder = path.resolve().parent
        if not folder.is_dir():
            raise InputError(f"{path}: folder {folder} does not exist")
        if not os.access(folder, os.W_OK):
            raise InputError(f"{path}: folder {folder} is not writable")
        if path.resolve() in resolved_inputs:
            raise InputError(f"{path}: would overwrite an input file")
        if path.is_dir():
            raise InputError(f"{path}: is a folder")
    if len({p.resolve() for p in given}) < len(given):
        raise InputError("the same output path is given twice")
