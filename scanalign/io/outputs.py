"""Checks of output paths, made before any heavy work starts."""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

from scanalign.errors import InputError

INPUT_FILE_NAME = re.compile(
    r"(?:(?:image|depth|normal|data)\d+\.(?:png|json)|(?:flow|flowdense)\d+\.png"
    r"|sequence\.json|dataset\.json|object\.ply)", re.IGNORECASE)
"""File names FORMAT.md gives a meaning in a scene, sequence or dataset folder: an
output by such a name in an input folder would become part of that input. A view's
names are refused with either suffix, since the reader counts image9.json or data9.png
as a file of view 9 (and then asks for its missing ones)."""


def input_files(path: Path) -> list[Path]:
    """Every file under `path` (or `path` itself): what no output may overwrite."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: does not exist")
    return [p for p in path.rglob("*") if p.is_file()] if path.is_dir() else [path]


def check_suffixes(outputs: Mapping[str, tuple[Path | None, str]]) -> None:
    """InputError for an output whose name does not end in its suffix; outputs maps a
    name for messages to (path or None = unused, suffix)."""
    for name, (path, suffix) in outputs.items():
        if path is not None and Path(path).suffix.lower() != suffix:
            raise InputError(f"{path}: the {name} output must end in {suffix}")


def check_output_paths(paths: Sequence[Path | None], inputs: Sequence[Path] = ()) -> None:
    """InputError for an output whose folder is missing or not writable, that is a
    folder, that would overwrite an input file or add a file by a name FORMAT.md
    reserves to an input folder, or that is named twice (None = unused)."""
    given = [Path(p) for p in paths if p is not None]
    resolved_inputs = {Path(p).resolve() for p in inputs}
    input_folders = {p.parent for p in resolved_inputs}
    seen: set[Path] = set()
    for path in given:
        resolved = path.resolve()
        folder = resolved.parent
        if not folder.is_dir():
            what = "is a file, not a folder" if folder.exists() else "does not exist"
            raise InputError(f"{path}: folder {folder} {what}")
        if not os.access(folder, os.W_OK):
            raise InputError(f"{path}: folder {folder} is not writable")
        if resolved in resolved_inputs:
            raise InputError(f"{path}: would overwrite an input file")
        if folder in input_folders and (INPUT_FILE_NAME.fullmatch(resolved.name)
                                        or _read_by_recording(resolved)):
            raise InputError(f"{path}: would add {resolved.name} to the input folder {folder}, "
                             "where it would be read as input")
        if path.is_dir():
            raise InputError(f"{path}: is a folder")
        if resolved in seen:
            raise InputError(f"{path}: is given as two outputs")
        seen.add(resolved)


def _read_by_recording(path: Path) -> bool:
    """Whether an RGB-D recording would read a file at `path`: an image in its color/ or
    depth/, a trajectory .log or an intrinsic JSON beside them."""
    from scanalign.io.rgbd import FRAME_SUFFIXES, INTRINSIC_NAMES, is_rgbd_recording

    folder = path.parent
    if folder.name in ("color", "depth") and is_rgbd_recording(folder.parent):
        return path.suffix.lower() in FRAME_SUFFIXES
    return is_rgbd_recording(folder) and (path.suffix.lower() == ".log" or path.name in INTRINSIC_NAMES)
