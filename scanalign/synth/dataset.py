"""Render a dataset split: many pair scenes in parallel, each folder appearing only when
complete, with a dataset.json manifest at the root."""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from scanalign.errors import InputError
from scanalign.geometry.raycast import MeshCaster
from scanalign.io.atomic import make_folder, write_json
from scanalign.io.dataset import MANIFEST, write_manifest
from scanalign.io.pairs import write_pair
from scanalign.synth.backgrounds import NUM_BACKGROUNDS
from scanalign.synth.objects import ObjectSpec, build_mesh, library_objects, user_objects
from scanalign.synth.pair import render_pair
from scanalign.synth.render import Realism
from scanalign.synth.sampling import PairOptions, intrinsics

GENERATOR = "scanalign.synth"
GENERATOR_VERSION = 3
"""Raised whenever the same seed would render different scenes; --resume refuses to mix."""
SPLIT_CODES = {"train": 0, "test": 1}

Progress = Callable[[str, int, int, str], None]


@dataclass(frozen=True)
class Job:
    """Everything a worker needs to render any scene of one split."""

    folder: str
    split: str
    seed: int
    objects: tuple[ObjectSpec, ...]
    options: PairOptions
    realism: Realism
    sensor_fraction: float
    nthreads: int


def scene_rng(seed: int, split: str, index: int) -> np.random.Generator:
    """The generator of scene `index`: its content depends on (seed, split, index) only."""
    return np.random.default_rng([seed, SPLIT_CODES[split], index])


def is_sensor_scene(job: Job, index: int) -> bool:
    """Whether scene `index` gets the job's sensor faults (none without any): a draw of
    its own generator, so that the choice leaves the scene's content (placement, light,
    noise) as it is."""
    if not job.realism.active:
        return False
    if job.sensor_fraction >= 1:
        return True
    draw = np.random.default_rng([job.seed, SPLIT_CODES[job.split], index, 1]).random()
    return bool(draw < job.sensor_fraction)


def scene_object(job: Job, index: int) -> ObjectSpec:
    """Objects take turns, so every object gets its share of any range of scenes."""
    return job.objects[index % len(job.objects)]


def split_objects(split: str, meshes: Path | None, library: bool,
                  extra_objects: int = 0) -> tuple[ObjectSpec, ...]:
    """The objects of a split: library objects (train: with `extra_objects` more members
    per family) and/or the meshes of a folder."""
    objects = library_objects(split, extra_objects) if library else []
    if meshes is not None:
        objects += user_objects(meshes)
    if not objects:
        raise InputError("no objects to render: give --meshes DIR or keep the library")
    return tuple(objects)


def parse_shard(shard: str) -> tuple[int, int]:
    """'I/N' (0 <= I < N) -> (I, N)."""
    try:
        i, n = (int(x) for x in shard.split("/"))
    except ValueError:
        raise InputError(f"bad shard '{shard}': expected I/N, e.g. 0/4") from None
    if n < 1 or not 0 <= i < n:
        raise InputError(f"bad shard '{shard}': need 0 <= I < N")
    return i, n


def shard_range(count: int, shard: tuple[int, int]) -> range:
    """The contiguous block of scene indices of shard (I, N)."""
    i, n = shard
    return range(i * count // n, (i + 1) * count // n)


def render_dataset(out: Path, split: str = "train", count: int = 1000,
                   options: PairOptions = PairOptions(), seed: int = 0, workers: int = 1,
                   shard: tuple[int, int] = (0, 1), resume: bool = False,
                   meshes: Path | None = None, library: bool = True,
                   realism: Realism = Realism(), progress: Progress | None = None,
                   extra_objects: int = 0, sensor_fraction: float = 1.0) -> int:
    """Render scenes OUT/<split>/00000 ... of one split; returns how many were rendered.

    realism: the sensor faults of a `sensor_fraction` of the scenes (chosen per scene by
    the seed), the others exact, so one split can train for clean and faulty depth.
    Scenes already complete are skipped with resume=True (and refused without it).
    progress(stage, done, total, status) is called as scenes finish.
    """
    out = Path(out)
    if count <= 0:
        raise InputError(f"count must be positive, got {count}")
    if workers < 1:
        raise InputError(f"workers must be at least 1, got {workers}")
    if split not in SPLIT_CODES:
        raise InputError(f"unknown split '{split}' (use train or test)")
    if not 0 <= sensor_fraction <= 1:
        raise InputError(f"sensor fraction must be 0 .. 1, got {sensor_fraction}")
    if not realism.active or sensor_fraction == 0:
        # Exact scenes however asked for: one record, so such splits resume each other.
        realism, sensor_fraction = Realism(), 1.0
    objects = split_objects(split, meshes, library, extra_objects)
    folder = out / split
    # Every check before the first write: a refused run leaves the folder as it was.
    manifest = claimed_manifest(out, split, manifest_entry(split, count, options, seed, objects,
                                                           realism, sensor_fraction))
    indices = list(shard_range(count, shard))
    todo = [i for i in indices if not (folder / scene_name(i)).is_dir()]
    if len(todo) < len(indices) and not resume:
        raise InputError(f"{folder}: holds {len(indices) - len(todo)} finished scenes of this "
                         "run; pass --resume to skip them, or use another folder")
    # The manifest before the split's folder: a folder with files but no manifest is
    # refused as someone else's (a shard starting beside this one, a rerun).
    make_folder(out)
    write_manifest(out, manifest)
    make_folder(folder)
    job = Job(str(folder), split, seed, objects, options, realism, sensor_fraction,
              1 if workers > 1 else 0)
    _run(job, todo, workers, progress)
    return len(todo)


def scene_name(index: int) -> str:
    return f"{index:05d}"


def _run(job: Job, todo: list[int], workers: int, progress: Progress | None) -> None:
    report = progress or (lambda *args: None)
    report("render", 0, len(todo), "")
    start = time.monotonic()
    if workers == 1 or len(todo) <= 1:
        _init_worker(job)
        results = map(_render_scene, todo)
        _consume(results, len(todo), start, report)
        return
    # spawn, not fork: Embree's thread pool in a parent that already rendered does not
    # survive a fork.
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(job,)) as pool:
        results = pool.imap_unordered(_render_scene, todo, chunksize=4)
        _consume(results, len(todo), start, report)


def _consume(results, total: int, start: float, report: Progress) -> None:
    for done, name in enumerate(results, 1):
        rate = done / max(time.monotonic() - start, 1e-9)
        report("render", done, total, f"{name} {rate:.1f} pairs/s")


_JOB: Job | None = None
_CASTERS: dict[ObjectSpec, MeshCaster] = {}


def _init_worker(job: Job) -> None:
    global _JOB
    _JOB = job


def _caster(spec: ObjectSpec, nthreads: int) -> MeshCaster:
    """One MeshCaster per object and process, built on first use."""
    if spec not in _CASTERS:
        _CASTERS[spec] = MeshCaster(*build_mesh(spec), nthreads=nthreads)
    return _CASTERS[spec]


def _render_scene(index: int) -> str:
    """Render scene `index` into a hidden folder beside its target, then rename it."""
    job = _JOB
    spec = scene_object(job, index)
    sensor = is_sensor_scene(job, index)
    pair = render_pair(spec, scene_rng(job.seed, job.split, index), job.options,
                       job.realism if sensor else Realism(), _caster(spec, job.nthreads))
    final = Path(job.folder) / scene_name(index)
    partial = Path(job.folder) / f".{scene_name(index)}.partial"
    if partial.exists():
        shutil.rmtree(partial)  # left by an interrupted run
    partial.mkdir()
    write_pair(partial, pair)
    write_json(partial / "scene.json", {"index": index, **pair.extra,
                                        "sensor": sensor})
    os.replace(partial, final)
    return final.name


def manifest_entry(split: str, count: int, options: PairOptions, seed: int,
                   objects: tuple[ObjectSpec, ...], realism: Realism,
                   sensor_fraction: float = 1.0) -> dict:
    """The manifest's record of one split: what fixes the content of its scenes."""
    return {
        "seed": seed,
        "count": count,
        "light": options.light,
        "size": [options.width, options.height],
        "angle_range_deg": [options.min_angle, options.max_angle],
        "turntable_axis_probability": options.turntable,
        "fill": list(options.fill),
        "K": intrinsics(options.width, options.height).tolist(),
        "objects": [spec.name for spec in objects],
        "backgrounds": NUM_BACKGROUNDS,
        "realism": asdict(realism),
        "sensor_fraction": sensor_fraction,
    }


def claimed_manifest(out: Path, split: str, entry: dict) -> dict:
    """OUT/dataset.json (or a new manifest) with this split's entry; nothing is written.

    Refuses a folder that holds anything but a synth dataset, and a split that was
    rendered with other settings (its scenes would not belong together). The recorded
    count is the largest asked for, so a split can be extended with --resume.
    """
    manifest_path = out / MANIFEST
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    manifest = {"generator": GENERATOR, "generator_version": GENERATOR_VERSION,
                "objects": {}, "splits": {}}
    if manifest_path.is_file():
        manifest = _read_manifest(manifest_path)
    elif out.is_dir() and any(out.iterdir()):
        raise InputError(f"{out}: holds files but no dataset.json; use an empty or new folder")
    old = manifest["splits"].get(split)
    # a scene depends on (seed, split, index) only, so a split may grow: count is free
    changed = sorted(k for k in entry if k != "count" and old and old.get(k) != entry[k])
    if changed:
        raise InputError(f"{out}: its {split} split was rendered with other settings "
                         f"({', '.join(changed)}); use another folder")
    entry = {**entry, "count": max(entry["count"], old["count"] if old else 0)}
    manifest["splits"][split] = entry
    manifest["objects"][split] = entry["objects"]
    return manifest


def _read_manifest(path: Path) -> dict:
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise InputError(f"{path}: not valid JSON") from None
    if not isinstance(manifest, dict) or manifest.get("generator") != GENERATOR:
        raise InputError(f"{path}: not a manifest of {GENERATOR}; use another folder")
    if manifest.get("generator_version") != GENERATOR_VERSION:
        raise InputError(f"{path}: made by generator version "
                         f"{manifest.get('generator_version')}, this is {GENERATOR_VERSION}")
    return manifest
