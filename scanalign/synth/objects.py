"""The object library: named, seeded procedural meshes, split into disjoint train and
test objects, plus user meshes loaded from a folder."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scanalign.errors import InputError
from scanalign.synth.families import FAMILIES
from scanalign.synth.shapes import normalise

OBJECT_RADIUS = 0.15
"""Metres from the object's centre to its farthest point (a tabletop object)."""

# objects per family: (train, test). 24 train and 8 test objects; every family but
# "cluster" has unseen test members.
_COUNTS = {
    "blob": (3, 1), "rock": (3, 1), "superquadric": (3, 1), "knot": (3, 1),
    "vase": (3, 1), "figurine": (2, 1), "animal": (2, 1), "cluster": (3, 0),
    "relief": (2, 1),
}


@dataclass(frozen=True)
class ObjectSpec:
    """One library object: `family` built from `seed`; or a user mesh when `path` is set."""

    name: str
    family: str
    seed: int
    path: str | None = None


def _member(family: str, k: int) -> ObjectSpec:
    """Member k of a family: its name and seed."""
    family_index = list(_COUNTS).index(family)
    return ObjectSpec(f"{family}-{k:02d}", family, 1000 * (family_index + 1) + k)


def _library() -> dict[str, list[ObjectSpec]]:
    splits: dict[str, list[ObjectSpec]] = {"train": [], "test": []}
    for family, (n_train, n_test) in _COUNTS.items():
        for k in range(n_train + n_test):
            splits["train" if k < n_train else "test"].append(_member(family, k))
    return splits


LIBRARY = _library()


def library_objects(split: str, extra_per_family: int = 0) -> list[ObjectSpec]:
    """The library objects of a split ('train' or 'test'); for 'train' with
    `extra_per_family` more members of every family, numbered after its test members (so
    the standard objects keep their names and seeds, and no test object is among them)."""
    if split not in LIBRARY:
        raise InputError(f"unknown split '{split}' (use train or test)")
    if extra_per_family < 0:
        raise InputError(f"extra objects per family must be >= 0, got {extra_per_family}")
    objects = list(LIBRARY[split])
    if split == "train":
        for family, (n_train, n_test) in _COUNTS.items():
            first = n_train + n_test
            objects += [_member(family, k) for k in range(first, first + extra_per_family)]
    return objects


def find_object(name: str) -> ObjectSpec:
    """A library object by name, from either split, extra train members included."""
    for spec in LIBRARY["train"] + LIBRARY["test"]:
        if spec.name == name:
            return spec
    family, _, number = name.rpartition("-")
    if family in _COUNTS and number.isdigit() and int(number) >= sum(_COUNTS[family]):
        return _member(family, int(number))
    names = ", ".join(s.name for s in LIBRARY["train"] + LIBRARY["test"])
    raise InputError(f"unknown object '{name}' (library objects: {names}, and extra train "
                     "members numbered after them)")


@functools.lru_cache(maxsize=64)
def build_mesh(spec: ObjectSpec) -> tuple[np.ndarray, np.ndarray]:
    """The object's mesh in its own frame, centred, farthest point at OBJECT_RADIUS.

    Returns vertices (V, 3) float64 metres and faces (F, 3) int64. Cached per process.
    """
    if spec.path is not None:
        vertices, faces = load_mesh_file(Path(spec.path))
    else:
        vertices, faces = FAMILIES[spec.family](np.random.default_rng(spec.seed))
    return normalise(vertices, OBJECT_RADIUS), faces


MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")


def user_objects(folder: Path) -> list[ObjectSpec]:
    """Specs of the meshes in `folder` (any format trimesh reads), checked readable."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder")
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if not paths:
        raise InputError(f"{folder}: holds no mesh file ({', '.join(MESH_SUFFIXES)})")
    specs = [ObjectSpec(f"user-{p.stem}", "user", 0, str(p.resolve())) for p in paths]
    for spec in specs:
        load_mesh_file(Path(spec.path))
    return specs


def load_mesh_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and faces (F, 3) of a mesh file; scenes are merged into one mesh."""
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as err:  # trimesh raises many types for unreadable files
        raise InputError(f"{path}: not a readable mesh ({err})") from None
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int64)
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), np.float64)
    if len(faces) == 0 or not np.isfinite(vertices).all() or np.ptp(vertices, 0).max() <= 0:
        raise InputError(f"{path}: the mesh is empty (no triangles)")
    return vertices, faces
