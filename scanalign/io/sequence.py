"""Sequences on disk (FORMAT.md): a folder of views 0..N-1, optional object.ply."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from scanalign.errors import InputError
from scanalign.io.dataset import is_dataset
from scanalign.io.views import list_view_ids, read_view
from scanalign.scan import View


@dataclass
class Sequence:
    """Views in numeric order; `view_ids` are their numbers in the folder; notes: what
    the reader has to say about them (an isolation that removed nothing)."""

    views: list[View]
    view_ids: list[int]
    folder: Path | None = None
    mesh_path: Path | None = None
    notes: tuple[str, ...] = ()

    @property
    def has_ground_truth(self) -> bool:
        return all(view.has_pose for view in self.views)


def read_sequence(folder: Path) -> Sequence:
    """Read every view of a sequence folder; all views must share one size."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder")
    ids = list_view_ids(folder)
    if not ids and is_dataset(folder):
        raise InputError(f"{folder}: is a pair dataset (train/, test/); align takes a sequence "
                         "of views, eval --gt measures a dataset")
    if not ids:
        raise InputError(f"{folder}: holds no views (expected image<k>.png, depth<k>.png, ...)")
    views = [read_view(folder, k) for k in ids]
    size = views[0].shape
    for k, view in zip(ids, views):
        if view.shape != size:
            raise InputError(
                f"{folder / f'depth{k}.png'}: size {view.shape[1]}x{view.shape[0]} differs from "
                f"view {ids[0]}'s {size[1]}x{size[0]}"
            )
    mesh = folder / "object.ply"
    return Sequence(views, ids, folder, mesh if mesh.is_file() else None, _renumbering(ids))


def _renumbering(ids: list[int]) -> tuple[str, ...]:
    """A note when the folder's view numbers are not 0..N-1: the reports number views by
    position."""
    moved = [(position, k) for position, k in enumerate(ids) if position != k]
    if not moved:
        return ()
    named = ", ".join(f"view {position} is depth{k}.png" for position, k in moved[:3])
    return (f"view numbers are not 0..{len(ids) - 1} ({len(ids)} views, the last depth{ids[-1]}.png): "
            f"messages and reports number the views by position ({named}"
            f"{', ...' if len(moved) > 3 else ''})",)
