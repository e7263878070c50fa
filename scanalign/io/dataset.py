"""Datasets on disk (FORMAT.md): train/ and test/ of five-digit pair scenes, dataset.json."""

from __future__ import annotations

import re
from pathlib import Path

from scanalign.errors import InputError
from scanalign.io.atomic import write_json
from scanalign.io.files import read_json_object

SPLITS = ("train", "test")
_SCENE = re.compile(r"^\d{5}$")
MANIFEST = "dataset.json"


def scene_folder(root: Path, split: str, index: int) -> Path:
    return Path(root) / split / f"{index:05d}"


def list_scenes(root: Path, split: str) -> list[Path]:
    """Complete scene folders of a split, in index order (temporary folders are skipped)."""
    folder = Path(root) / split
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_dir() and _SCENE.match(p.name))


def read_manifest(root: Path) -> dict:
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise InputError(f"{path}: file is missing (not a scanalign dataset?)")
    return read_json_object(path)


def manifest_splits(root: Path) -> dict[str, dict]:
    """The split entries of ROOT/dataset.json ({} without a readable one): what the
    manifest records of each split, whatever else it holds."""
    try:
        manifest = read_manifest(root)
    except InputError:
        return {}  # missing or damaged: the dataset's readers name it
    splits = manifest.get("splits")
    return {k: v for k, v in splits.items() if isinstance(v, dict)} if isinstance(splits, dict) else {}


def recorded_count(entry: dict) -> int | None:
    """The scene count a split's manifest entry records (None: none)."""
    count = entry.get("count")
    return count if isinstance(count, int) else None


def write_manifest(root: Path, manifest: dict) -> None:
    write_json(Path(root) / MANIFEST, manifest)


def is_dataset(root: Path) -> bool:
    root = Path(root)
    return (root / MANIFEST).is_file() or any((root / s).is_dir() for s in SPLITS)


def scene_info(folder: Path) -> dict[str, str]:
    """{'object', 'light'} of a pair scene: its scene.json (written by synth), else the
    light of its split in the dataset's dataset.json, else 'unknown'."""
    info = {"object": "unknown", "light": "unknown"}
    path = Path(folder) / "scene.json"
    if path.is_file():
        scene = read_json_object(path)
        info.update({k: str(scene[key]) for k, key in (("object", "object"), ("light", "light_mode"))
                     if key in scene})
    if info["light"] == "unknown" and (folder.parent.parent / MANIFEST).is_file():
        split = read_manifest(folder.parent.parent).get("splits", {}).get(folder.parent.name, {})
        if split.get("light") in ("consistent", "inconsistent"):
            info["light"] = split["light"]
    return info
