"""Shape families of the object library. Each `make_<family>(rng)` returns a mesh
(vertices (V, 3), faces (F, 3)) of size about 1, with detail at several scales and no
rotational symmetry (a shape that matches itself under a rotation teaches no pose)."""

from __future__ import annotations

import numpy as np

from scanalign.geometry.transforms import axis_angle_to_matrix, random_rotation
from scanalign.synth.noise import ValueNoise, random_unit_vectors
from scanalign.synth.shapes import displace, merge, revolve, sphere_directions, tube

Mesh = tuple[np.ndarray, np.ndarray]


def _lumps(dirs: np.ndarray, rng: np.random.Generator, count: int, height: float) -> np.ndarray:
    """Sum of `count` Gaussian bumps on the sphere of directions; (V,) radial offsets."""
    centres = random_unit_vectors(rng, count)
    heights = rng.uniform(-0.5, 1.0, count) * height
    widths = rng.uniform(0.05, 0.3, count)
    return (heights * np.exp(-(1 - dirs @ centres.T) / widths)).sum(1)


def _axes(rng: np.random.Generator, low: float, high: float) -> np.ndarray:
    """Anisotropic scale (3,) with clearly different axes, so shapes are not spherical."""
    return np.array([1.0, rng.uniform(low, high), rng.uniform(low * 0.7, high * 0.8)])


def make_blob(rng: np.random.Generator) -> Mesh:
    """A harmonics-like deformed, noise-displaced and lumpy ellipsoid."""
    dirs, faces = sphere_directions(5)
    noise = ValueNoise(rng)
    r = (1 + 0.35 * noise.fbm(dirs, 0.9, 2) + _lumps(dirs, rng, 6, 0.35)
         + 0.04 * noise.fbm(dirs, 4.0, 3))
    v = dirs * r[:, None] * _axes(rng, 0.5, 0.9)
    v = v @ random_rotation(rng).T
    return displace(v, faces, 0.012 * noise.fbm(v, 12.0, 2)), faces


def make_rock(rng: np.random.Generator) -> Mesh:
    """A rough stone: noisy ellipsoid with flat fracture facets cut by random planes."""
    dirs, faces = sphere_directions(5)
    noise = ValueNoise(rng)
    v = dirs * (1 + 0.25 * noise.fbm(dirs, 1.3, 3))[:, None] * _axes(rng, 0.55, 0.9)
    for normal in random_unit_vectors(rng, rng.integers(3, 7)):
        offset = rng.uniform(0.45, 0.8)
        beyond = np.maximum(v @ normal - offset, 0)
        v = v - beyond[:, None] * normal  # project onto the plane: a flat facet
    ridged = 1 - np.abs(noise.fbm(v, 5.0, 3))
    return displace(v, faces, 0.035 * ridged + 0.01 * noise.fbm(v, 16.0, 2)), faces


def make_superquadric(rng: np.random.Generator) -> Mesh:
    """A superquadric (boxy to pinched) with taper, twist and bend, plus fine dents."""
    dirs, faces = sphere_directions(5)
    e1, e2 = rng.choice([rng.uniform(0.25, 0.6), rng.uniform(1.3, 1.8)], 2)
    a = _axes(rng, 0.45, 0.85)
    x, y, z = (np.abs(dirs) / a).T
    f = (x ** (2 / e2) + y ** (2 / e2)) ** (e2 / e1) + z ** (2 / e1)
    v = dirs * (f ** (-e1 / 2))[:, None]  # the point of the surface along each direction
    taper, twist, bend = rng.uniform(-0.5, 0.5), rng.uniform(-1.2, 1.2), rng.uniform(-0.4, 0.4)
    v[:, :2] *= (1 + taper * v[:, 2:3])
    angle = twist * v[:, 2]
    c, s = np.cos(angle), np.sin(angle)
    v[:, 0], v[:, 1] = c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]
    v[:, 0] += bend * v[:, 2] ** 2
    noise = ValueNoise(rng)
    return displace(v, faces, 0.015 * noise.fbm(v, 8.0, 3)), faces


def make_knot(rng: np.random.Generator) -> Mesh:
    """A tube of varying radius along a perturbed torus knot (closed) or a random coil."""
    t = np.linspace(0, 2 * np.pi, 640, endpoint=False)
    if rng.random() < 0.6:
        p, q = [(2, 3), (3, 2), (2, 5), (3, 4)][rng.integers(4)]
        ring = 1 + 0.45 * np.cos(q * t)
        curve = np.stack([ring * np.cos(p * t), ring * np.sin(p * t), 0.45 * np.sin(q * t)], 1)
        closed = True
    else:
        curve = np.stack([np.sin(t * 0.5 * k + ph) for k, ph in
                          zip(rng.uniform(1.0, 2.2, 3), rng.uniform(0, np.pi, 3))], 1)
        curve += 0.3 * np.stack([np.cos(3.1 * t), np.sin(2.3 * t), np.cos(1.7 * t)], 1)
        closed = False
    for k in range(1, 4):  # low-frequency wobble breaks the knot's p-fold symmetry
        curve += rng.normal(0, 0.06 / k, (1, 3)) * np.sin(k * t[:, None] + rng.uniform(0, 6, 3))
    phase = rng.uniform(0, 2 * np.pi)
    radius = rng.uniform(0.1, 0.15) * (1 + 0.35 * np.sin(t + phase) + 0.15 * np.sin(5 * t))
    v, faces = tube(curve, radius, sides=36, closed=closed)
    noise = ValueNoise(rng)
    return displace(v, faces, 0.008 * noise.fbm(v, 10.0, 2)), faces


def _bumpy_profile(rng: np.random.Generator, z: np.ndarray, base: float) -> np.ndarray:
    """Radius along z (M,) in [0, 1]: a base radius plus random bulges and grooves."""
    r = np.full_like(z, base)
    for _ in range(rng.integers(2, 5)):
        r += rng.uniform(-0.12, 0.25) * np.exp(-((z - rng.uniform(0, 1)) / rng.uniform(0.08, 0.3)) ** 2)
    for _ in range(rng.integers(1, 4)):  # engraved rings
        r -= 0.015 * np.exp(-((z - rng.uniform(0.1, 0.9)) / 0.012) ** 2)
    return np.maximum(r, 0.04)


def _relief(noise: ValueNoise, amplitude: float):
    """Radius modulation of a surface of revolution: noise reliefs, which also break the
    rotational symmetry."""
    def modulate(theta: np.ndarray, s: np.ndarray) -> np.ndarray:
        p = np.stack([np.cos(theta), np.sin(theta), 3 * s], -1).reshape(-1, 3)
        return 1 + amplitude * noise.fbm(p, 3.0, 3).reshape(theta.shape)
    return modulate


def make_vase(rng: np.random.Generator) -> Mesh:
    """A hollow vase or jug (wall with a lip, visible inside) with reliefs and a handle."""
    z = np.linspace(0, 1, 90)
    outer = _bumpy_profile(rng, z, rng.uniform(0.2, 0.35))
    wall = 0.03
    floor = 0.08
    zi = np.linspace(1, floor, 60)
    inner = np.interp(zi, z, outer) - wall
    profile = np.concatenate([
        [[0.01, 0.0]], np.stack([outer, z], 1), [[outer[-1] - wall / 2, 1.01]],
        np.stack([inner, zi], 1), [[0.01, floor]]])
    noise = ValueNoise(rng)
    parts = [revolve(profile, 160, _relief(noise, 0.03))]
    if rng.random() < 0.75:
        z0, z1 = sorted(rng.uniform(0.3, 0.9, 2))
        z1 = max(z1, z0 + 0.25)
        u = np.linspace(0, np.pi, 80)
        reach = rng.uniform(0.15, 0.3)
        hz = z0 + (z1 - z0) * (1 - np.cos(u)) / 2
        hx = np.interp(hz, z, outer) - 0.01 + reach * np.sin(u)
        curve = np.stack([hx, np.zeros_like(u), hz], 1)
        parts.append(tube(curve, np.full(len(u), rng.uniform(0.025, 0.045)), sides=20))
    v, f = merge(parts)
    return v - [0, 0, 0.5], f


def make_figurine(rng: np.random.Generator) -> Mesh:
    """A turned figurine (stacked bulbs, closed) with off-axis attachments (a crest, a
    nose, a wing) so no rotation about its axis maps it onto itself."""
    z = np.linspace(0, 1.6, 150)
    r = _bumpy_profile(rng, z / 1.6, 0.15) * np.clip(np.sin(np.pi * z / 1.6) * 4, 0, 1)
    r[0] = r[-1] = 0.005
    noise = ValueNoise(rng)
    parts = [revolve(np.stack([r, z], 1), 140, _relief(noise, 0.04))]
    dirs, faces = sphere_directions(3)
    for _ in range(rng.integers(2, 4)):
        height = rng.uniform(0.3, 1.4)
        angle = rng.uniform(0, 2 * np.pi)
        radial = np.interp(height, z, r)
        scale = np.array([rng.uniform(0.1, 0.25), rng.uniform(0.03, 0.08), rng.uniform(0.08, 0.2)])
        centre = np.array([np.cos(angle) * radial, np.sin(angle) * radial, height])
        rot = axis_angle_to_matrix(np.array([0, 0, 1.0]), angle)
        parts.append((dirs * scale @ rot.T + centre, faces))
    v, f = merge(parts)
    return v - [0, 0, 0.8], f


def make_animal(rng: np.random.Generator) -> Mesh:
    """A four-legged animal of overlapping parts: body, neck, head with snout and thin
    ears, legs and a curved tail."""
    dirs, faces = sphere_directions(4)
    noise = ValueNoise(rng)
    length, girth = rng.uniform(0.7, 1.0), rng.uniform(0.4, 0.55)
    body = dirs * [length, girth, girth * rng.uniform(0.9, 1.2)]
    body = displace(body, faces, 0.02 * noise.fbm(body, 4.0, 3))
    head_c = np.array([length * 1.05, 0, girth * rng.uniform(0.8, 1.6)])
    head_r = rng.uniform(0.22, 0.32)
    s = np.linspace(0, 1, 30)[:, None]
    neck_base = np.array([0.7 * length, 0, 0.4 * girth])
    neck = tube(neck_base + s * (head_c - neck_base), np.full(30, 0.6 * head_r), 20)
    parts = [(body, faces), neck, (dirs * head_r + head_c, faces),
             (dirs * [head_r * 0.8, head_r * 0.45, head_r * 0.4] + head_c + [head_r, 0, -0.05], faces)]
    ear_size = np.array([0.05, 0.025, rng.uniform(0.12, 0.25)]) * [1, 4, 1]
    for side in (-1, 1):
        ear = dirs * ear_size @ axis_angle_to_matrix([1, 0, 0], side * 0.4).T
        parts.append((ear + head_c + [-0.05, side * head_r * 0.6, head_r * 0.9], faces))
    leg_len = rng.uniform(0.45, 0.7)
    for x in (-0.65 * length, 0.6 * length):
        for y in (-0.55 * girth, 0.55 * girth):
            s = np.linspace(0, 1, 30)[:, None]
            top = np.array([x, y, -0.3 * girth])
            foot = top + [rng.uniform(-0.15, 0.15), 0, -leg_len]
            parts.append(tube(top + s * (foot - top), np.full(30, rng.uniform(0.09, 0.14)), 20))
    s = np.linspace(0, 1, 50)[:, None]
    tail = np.array([-length, 0, 0.1]) + s * [-0.35, 0, 0] + np.sin(s * 3) * [0, rng.uniform(-0.3, 0.3), 0.3]
    parts.append(tube(tail, 0.08 * (1 - 0.6 * s[:, 0]), 16))
    return merge(parts)


def make_cluster(rng: np.random.Generator) -> Mesh:
    """A pile of several overlapping small rocks and blobs of different sizes."""
    parts = []
    for k in range(rng.integers(3, 6)):
        v, f = (make_rock if k % 2 else make_blob)(rng)
        scale = rng.uniform(0.35, 0.7)
        parts.append((v * scale + rng.normal(0, 0.35, 3), f))
    return merge(parts)


def make_relief(rng: np.random.Generator) -> Mesh:
    """A rounded tablet with engraved grooves and embossed patches (thin in one axis)."""
    dirs, faces = sphere_directions(5)
    e = rng.uniform(0.2, 0.4)
    a = np.array([1.0, rng.uniform(0.55, 0.9), rng.uniform(0.12, 0.25)])
    x, y, z = (np.abs(dirs) / a).T
    f = x ** (2 / e) + y ** (2 / e) + z ** (2 / e)
    v = dirs * (f ** (-e / 2))[:, None]
    v[:, 2] += rng.uniform(-0.3, 0.3) * v[:, 0] ** 2  # a slight warp
    noise = ValueNoise(rng)
    lines = noise.fbm(v, 2.5, 3)
    groove = -0.03 * np.clip(1 - (lines / 0.06) ** 2, 0, None)
    emboss = 0.035 * np.clip((noise.fbm(v + 7.0, 1.8, 2) - 0.25) * 8, 0, 1)
    return displace(v, faces, groove + emboss), faces


FAMILIES = {
    "blob": make_blob,
    "rock": make_rock,
    "superquadric": make_superquadric,
    "knot": make_knot,
    "vase": make_vase,
    "figurine": make_figurine,
    "animal": make_animal,
    "cluster": make_cluster,
    "relief": make_relief,
}
