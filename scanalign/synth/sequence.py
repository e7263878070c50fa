"""Turntable sequences: a fixed camera and light, the object turning about the vertical
axis in equal steps; views 0 .. N-1 with ground-truth poses, plus the object's mesh."""

from __future__ import annotations

import dataclasses
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scanalign.errors import InputError
from scanalign.geometry.raycast import MeshCaster
from scanalign.geometry.transforms import axis_angle_to_matrix, look_at, random_rotation
from scanalign.io.atomic import atomic_path, make_folder, write_json
from scanalign.io.views import write_view
from scanalign.synth.dataset import GENERATOR, GENERATOR_VERSION, Progress
from scanalign.synth.noise import random_unit_vectors
from scanalign.synth.objects import (
    OBJECT_RADIUS,
    ObjectSpec,
    build_mesh,
    find_object,
    library_objects,
)
from scanalign.synth.pair import random_appearance
from scanalign.synth.render import Realism, render_view
from scanalign.synth.sampling import UP, Camera, intrinsics

SEQUENCE_LIGHTS = ("consistent", "inconsistent")


@dataclass(frozen=True)
class TurntableRig:
    """The fixed set-up. camera: world extrinsics (world = the turntable's frame at view
    0); light: (3,) world position at view 0; R_world_from_object: (3, 3) how the object
    sits on the table."""

    camera: Camera
    light: np.ndarray
    R_world_from_object: np.ndarray


def sample_rig(rng: np.random.Generator, width: int, height: int) -> TurntableRig:
    """A camera 10-45 degrees above the table looking at the object, a light near it."""
    K = intrinsics(width, height)
    distance = OBJECT_RADIUS * K[1, 1] / (rng.uniform(0.85, 1.1) * height / 2)
    azimuth, elevation = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(10, 45))
    direction = np.array([np.cos(azimuth) * np.cos(elevation),
                          np.sin(azimuth) * np.cos(elevation), np.sin(elevation)])
    R, t = look_at(direction * distance, np.zeros(3), UP)
    turn = axis_angle_to_matrix(random_unit_vectors(rng, 1)[0], np.radians(rng.uniform(10, 45)))
    light = turn @ direction * distance * rng.uniform(1.0, 2.0)
    return TurntableRig(Camera(K, R, t, width, height), light, random_rotation(rng))


def render_sequence(out: Path, n_views: int = 8, step_deg: float = 45.0,
                    obj: ObjectSpec | str | int = 0, light: str = "inconsistent",
                    size: tuple[int, int] = (320, 256), seed: int = 0,
                    realism: Realism = Realism(), progress: Progress | None = None) -> Path:
    """Render a turntable sequence into the folder `out` (which must not hold anything).

    obj: a spec, a library object's name, or an index into the test objects.

    light: 'inconsistent' (the light stays with the camera while the object turns: the
    shading moves over the object) or 'consistent' (the light turns with the object).
    View k's R, t map the object's frame at view 0 to camera k, so relative poses are the
    ground truth; object.ply is the mesh in that frame. Returns `out`.
    """
    out = Path(out)
    spec = _resolve(obj)
    _check_sequence_args(out, n_views, step_deg, light, size)
    rng = np.random.default_rng([seed, 2])
    rig = sample_rig(rng, *size)
    appearance, background = random_appearance(rng)
    vertices, faces = build_mesh(spec)
    caster = MeshCaster(vertices, faces)
    make_folder(out.parent)
    partial = out.parent / f".{out.name}.partial"
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir()
    report = progress or (lambda *args: None)
    try:
        for k in range(n_views):
            report("render", k, n_views, f"view {k}")
            turn = axis_angle_to_matrix(UP, np.radians(k * step_deg))  # table at view k
            camera = Camera(rig.camera.K, rig.camera.R @ turn, rig.camera.t, *size)
            light_k = turn.T @ rig.light if light == "inconsistent" else rig.light
            # the backdrop stands still with the camera, not with the turning object
            backdrop = dataclasses.replace(appearance.background,
                                           rotation=appearance.background.rotation @ turn)
            view = render_view(caster, rig.R_world_from_object, camera, light_k,
                               dataclasses.replace(appearance, background=backdrop), rng,
                               realism).view
            write_view(partial, k, view)
        report("render", n_views, n_views, "mesh")
        _write_mesh(partial / "object.ply", vertices @ rig.R_world_from_object.T, faces)
        write_json(partial / "sequence.json", {
            "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "object": spec.name,
            "views": n_views, "step_deg": step_deg, "axis": UP.tolist(), "light": light,
            "size": list(size), "seed": seed, "background": background,
            "albedo": appearance.albedo.kind, "realism": realism.__dict__,
        })
        if out.exists():
            out.rmdir()  # empty, checked above
        os.replace(partial, out)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)  # interrupted or failed: leave nothing
        raise
    return out


def _resolve(obj: ObjectSpec | str | int) -> ObjectSpec:
    if isinstance(obj, str):
        return find_object(obj)
    if isinstance(obj, (int, np.integer)):
        tests = library_objects("test")
        return tests[int(obj) % len(tests)]
    return obj


def choose_object(objects: tuple[ObjectSpec, ...], name: str | None, seed: int) -> ObjectSpec:
    """The object called `name` among `objects`, or one chosen by the seed."""
    if name is None:
        return objects[seed % len(objects)]
    for spec in objects:
        if spec.name == name:
            return spec
    raise InputError(f"unknown object '{name}' (choose from {', '.join(s.name for s in objects)})")


def _check_sequence_args(out: Path, n_views: int, step_deg: float, light: str, size) -> None:
    if n_views < 2:
        raise InputError(f"a sequence needs at least 2 views, got {n_views}")
    if not 0 < abs(step_deg) < 360:
        raise InputError(f"step must be between -360 and 360 degrees, not 0; got {step_deg}")
    if light not in SEQUENCE_LIGHTS:
        raise InputError(f"unknown light mode '{light}' for a sequence "
                         f"(use {', '.join(SEQUENCE_LIGHTS)})")
    if min(size) < 8:
        raise InputError(f"image size {size[0]}x{size[1]} is too small (8x8 at least)")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out}: already exists and is not empty; choose a new folder")


def _write_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """The mesh as binary PLY (metres, world frame)."""
    import trimesh

    with atomic_path(path) as tmp:
        trimesh.Trimesh(vertices, faces, process=False).export(tmp)
