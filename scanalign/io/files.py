"""Reading input files with one-line errors: text, JSON and images.

Every failure to read an input (missing, unreadable, not text, not the format) is an
InputError naming the file, never a traceback; image decoders' own messages (libpng
prints its errors on stderr) are kept off the terminal, since the error says it all.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from scanalign.errors import InputError

JPEG_SUFFIXES = (".jpg", ".jpeg")
JPEG_END = b"\xff\xd9"
"""The marker a whole JPEG ends with: OpenCV decodes a truncated one without a word,
its lost rows grey."""


def read_bytes(path: Path) -> bytes:
    """The file's bytes; InputError when it is missing or cannot be read."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a file")
    if not path.is_file():
        raise InputError(f"{path}: file is missing")
    try:
        return path.read_bytes()
    except OSError as err:
        raise InputError(f"{path}: cannot be read ({err.strerror or err})") from None


def read_text(path: Path) -> str:
    """The file as UTF-8 text; InputError as `read_bytes`, or when it is not text."""
    try:
        return read_bytes(path).decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None


def read_json(path: Path) -> object:
    """The parsed JSON of a file; InputError as `read_text`, or when it is not JSON."""
    try:
        return json.loads(read_text(path))
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: not valid JSON ({err})") from None


def read_json_object(path: Path) -> dict:
    """`read_json` of a file that must hold a JSON object; InputError otherwise."""
    data = read_json(path)
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    return data


def read_image(path: Path, flags: int) -> np.ndarray | None:
    """cv2.imdecode of the file with `flags`, None when it does not decode (OpenCV's
    convention); InputError when it cannot be read, or is a JPEG cut short."""
    data = read_bytes(path)
    if Path(path).suffix.lower() in JPEG_SUFFIXES and not data.rstrip(b"\0").endswith(JPEG_END):
        raise InputError(f"{path}: JPEG is truncated (no end marker)")
    with stderr_silenced():
        return cv2.imdecode(np.frombuffer(data, np.uint8), flags)


@contextlib.contextmanager
def stderr_silenced() -> Iterator[None]:
    """File descriptor 2 points at /dev/null inside (C libraries write there directly:
    libpng's errors on reading, RPly's on a failed PLY write)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def image_sha256s(paths) -> tuple[str, ...]:
    """The sha256 (hex) of each image's decoded pixels with their type and shape: the
    same for a file compressed again without changing a pixel. InputError as
    `read_image` for a file that is missing or not an image."""
    digests = []
    for path in paths:
        pixels = read_image(Path(path), cv2.IMREAD_UNCHANGED)
        if pixels is None:
            raise InputError(f"{path}: not a readable image")
        digest = hashlib.sha256(f"{pixels.dtype}{pixels.shape}".encode())
        digest.update(np.ascontiguousarray(pixels).tobytes())
        digests.append(digest.hexdigest())
    return tuple(digests)
