"""Atomic writes: a temporary file in the target's folder, then a rename; inside
`all_or_nothing`, the renames of several outputs wait until every one is written."""

from __future__ import annotations

import contextlib
import contextvars
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from scanalign.errors import OutputError

# (temporary, target) renames held back by the `all_or_nothing` block in progress.
_pending: contextvars.ContextVar[list[tuple[Path, Path]] | None] = contextvars.ContextVar(
    "pending_renames", default=None)


@contextlib.contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """Yield a temporary path with the target's suffix; rename it onto `target` on success.

    The suffix is kept because writers such as Open3D and OpenCV choose the format by it.
    An OSError while writing (a full disk, no permission) becomes an OutputError naming
    `target`; nothing is left behind. Inside `all_or_nothing` the rename waits for the
    block's end.
    """
    target = Path(target)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=target.suffix, dir=target.parent)
    except OSError as err:
        raise OutputError(f"{target}: could not be written: {err.strerror or err}") from err
    os.close(fd)
    # mkstemp makes the file private (0600); give it the mode a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    tmp_path = Path(tmp)
    kept = False
    try:
        yield tmp_path
        pending = _pending.get()
        if pending is None:
            os.replace(tmp_path, target)
        else:
            pending.append((tmp_path, target))
            kept = True
    except OSError as err:
        raise OutputError(f"{target}: could not be written: {err.strerror or err}") from err
    finally:
        if not kept:
            tmp_path.unlink(missing_ok=True)


@contextlib.contextmanager
def all_or_nothing() -> Iterator[None]:
    """A block whose atomic writes land together: each output is written to its
    temporary file, and only when the block ends without an error are they all renamed
    into place; otherwise every temporary is deleted. A run that fails while writing its
    third output (the disk full) leaves neither of the first two. The renames, in the
    files' own folders, come last; one that fails (or is interrupted) leaves those
    before it done and deletes the temporaries after it. A block inside another lands
    with the outer one."""
    if _pending.get() is not None:
        yield
        return
    pending: list[tuple[Path, Path]] = []
    token = _pending.set(pending)
    try:
        yield
    except BaseException:
        _discard(pending)
        raise
    finally:
        _pending.reset(token)
    for i, (tmp, target) in enumerate(pending):
        try:
            os.replace(tmp, target)
        except BaseException as err:
            _discard(pending[i:])
            if isinstance(err, OSError):
                raise OutputError(f"{target}: could not be written: {err.strerror or err}") from err
            raise


def _discard(pending: list[tuple[Path, Path]]) -> None:
    for tmp, _ in pending:
        tmp.unlink(missing_ok=True)


def remove_torn_writes(target: Path) -> None:
    """Delete the temporary files `atomic_path` left beside `target` when the process
    was killed while writing it."""
    target = Path(target)
    for torn in target.parent.glob(f".{target.stem}.*{target.suffix}"):
        torn.unlink(missing_ok=True)


def make_folder(folder: Path) -> None:
    """Create `folder` and its parents (an existing one is fine); an OSError (a parent
    that is a file, no permission) becomes an OutputError naming the folder."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{folder}: could not be created: {err.strerror or err}") from err


def write_bytes(target: Path, data: bytes) -> None:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def write_json(target: Path, obj) -> None:
    write_bytes(target, (json.dumps(obj, indent=2) + "\n").encode())
