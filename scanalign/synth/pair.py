"""A pair scene: two rendered views and their exact ground-truth flows."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from scanalign.geometry.raycast import MeshCaster
from scanalign.scan import FlowField, PairScene
from scanalign.synth.backgrounds import random_background
from scanalign.synth.objects import ObjectSpec, build_mesh, find_object
from scanalign.synth.render import Appearance, Realism, RenderedView, object_camera, render_view
from scanalign.synth.sampling import Camera, PairOptions, PairSetup, sample_pair
from scanalign.synth.shading import random_material, random_sensor
from scanalign.synth.textures import random_albedo

VISIBILITY_SLACK = 1e-3
"""Fraction of the camera-to-point distance by which a blocker must lie in front of the
point to occlude it (about 0.5 mm here): the point itself is on the surface."""


def random_appearance(rng: np.random.Generator) -> tuple[Appearance, str]:
    """Albedo, material, sensor and background of one scene; with the background's name."""
    background, name = random_background(rng)
    return Appearance(random_albedo(rng), random_material(rng), random_sensor(rng),
                      background), name


def flows(a: RenderedView, b: RenderedView, camera_b: Camera, caster: MeshCaster
          ) -> tuple[FlowField, FlowField]:
    """Sparse and dense flow from view a to view b.

    camera_b: view b's camera in the object frame. Dense: every pixel of a with depth,
    moved to where its surface point projects in b. Sparse: those that b sees, i.e.
    inside b's image, not occluded (a ray from b's centre towards the point meets
    nothing before it) and not in a sensor hole of b.
    """
    h, w = a.hit.shape
    mask = a.view.mask
    points = a.points[mask].astype(np.float64)
    in_b = points @ camera_b.R.T + camera_b.t
    z = in_b[:, 2]
    front = z > 1e-6
    uv = (in_b @ camera_b.K.T)[:, :2] / np.where(front, z, 1.0)[:, None]
    ys, xs = np.nonzero(mask)
    flow = np.zeros((h, w, 2), np.float32)
    flow[mask] = uv - np.stack([xs, ys], 1)
    dense = np.zeros((h, w), bool)
    dense[mask] = front
    inside = front & (uv[:, 0] > -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] > -0.5) & (uv[:, 1] < h - 0.5)
    visible = inside.copy()
    visible[inside] = ~caster.blocked(camera_b.centre, points[inside], far=1 - VISIBILITY_SLACK)
    if b.holes.any():
        col = np.clip(np.rint(uv[visible, 0]).astype(int), 0, w - 1)
        row = np.clip(np.rint(uv[visible, 1]).astype(int), 0, h - 1)
        visible[visible] = ~b.holes[row, col]
    sparse = np.zeros((h, w), bool)
    sparse[mask] = visible
    return (FlowField(np.where(sparse[..., None], flow, 0), sparse),
            FlowField(np.where(dense[..., None], flow, 0), dense))


def render_pair(obj: ObjectSpec | str, seed: int | Sequence[int] | np.random.Generator,
                options: PairOptions = PairOptions(), realism: Realism = Realism(),
                caster: MeshCaster | None = None) -> PairScene:
    """Render one pair scene of a library object (by spec or name) or a user mesh.

    seed: everything random in the scene (placement, light, appearance, noise) comes from
    it. caster: a prepared MeshCaster of the object's mesh, to reuse across scenes.
    Returns a PairScene with sparse and dense flows both ways; `extra` describes the scene.
    """
    spec = find_object(obj) if isinstance(obj, str) else obj
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    caster = caster or MeshCaster(*build_mesh(spec))
    setup = sample_pair(rng, options)
    appearance, background = random_appearance(rng)
    views = [render_view(caster, setup.R_world_from_object, setup.cameras[k], setup.lights[k],
                         appearance, rng, realism) for k in (0, 1)]
    cams_obj = [object_camera(c, setup.R_world_from_object) for c in setup.cameras]
    flow01, dense01 = flows(views[0], views[1], cams_obj[1], caster)
    flow10, dense10 = flows(views[1], views[0], cams_obj[0], caster)
    extra = _describe(spec, setup, appearance, background)
    return PairScene(views[0].view, views[1].view, flow01, flow10, dense01, dense10, extra)


def _describe(spec: ObjectSpec, setup: PairSetup, appearance: Appearance, background: str) -> dict:
    """What scene.json records: enough to stratify results by object, angle and light."""
    return {
        "object": spec.name,
        "family": spec.family,
        "angle_deg": round(setup.angle, 4),
        "axis": [round(float(x), 6) for x in setup.axis],
        "light_mode": setup.light_mode,
        "light_motion": setup.light_motion,
        "albedo": appearance.albedo.kind,
        "background": background,
        "R_world_from_object": np.round(setup.R_world_from_object, 9).tolist(),
    }
