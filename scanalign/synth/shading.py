"""Grayscale image formation: a point light with Lambert, Blinn-Phong specular, ambient
and cast shadows, then exposure, sensor noise and gamma."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Material:
    """ambient, diffuse, specular: weights; shininess: Blinn-Phong exponent."""

    ambient: float
    diffuse: float
    specular: float
    shininess: float


@dataclass(frozen=True)
class Sensor:
    """gain: exposure factor; noise: std of Gaussian noise added to the gamma-encoded
    [0, 1] intensity (as it appears in the 8-bit image); gamma: encoding exponent (the
    image stores intensity ** (1 / gamma))."""

    gain: float
    noise: float
    gamma: float = 2.2


def random_material(rng: np.random.Generator) -> Material:
    """From matte to glossy; some objects have no specular highlight at all."""
    specular = 0.0 if rng.random() < 0.25 else float(rng.uniform(0.05, 0.5))
    return Material(ambient=float(rng.uniform(0.03, 0.2)), diffuse=float(rng.uniform(0.7, 1.0)),
                    specular=specular, shininess=float(rng.uniform(8.0, 80.0)))


def random_sensor(rng: np.random.Generator) -> Sensor:
    return Sensor(gain=float(rng.uniform(0.55, 1.0)), noise=float(rng.uniform(0.002, 0.012)))


def shade(points: np.ndarray, normals: np.ndarray, albedo: np.ndarray, eye: np.ndarray,
          light: np.ndarray, lit: np.ndarray, material: Material,
          reference_distance: float) -> np.ndarray:
    """Linear radiance of surface points.

    points, normals: (N, 3) in one frame (normals unit, towards the eye); albedo: (N,);
    eye, light: (3,) positions in that frame; lit: (N,) bool, False in cast shadow;
    reference_distance: metres at which the light's irradiance is 1 (inverse-square).
    Returns (N,) float32, about [0, 1.5].
    """
    to_light = light - points
    dist = np.linalg.norm(to_light, axis=1, keepdims=True)
    l = to_light / dist
    v = eye - points
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    n_dot_l = np.sum(normals * l, axis=1)
    irradiance = (reference_distance / dist[:, 0]) ** 2 * lit * (n_dot_l > 0)
    h = l + v
    h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-9)
    highlight = np.maximum(np.sum(normals * h, axis=1), 0) ** material.shininess
    direct = material.diffuse * albedo * np.maximum(n_dot_l, 0) + material.specular * highlight
    return (material.ambient * albedo + irradiance * direct).astype(np.float32)


def expose(radiance: np.ndarray, sensor: Sensor, rng: np.random.Generator) -> np.ndarray:
    """(H, W) linear radiance -> (H, W) uint8 image: gain, noise, clipping, gamma."""
    encoded = np.clip(radiance * sensor.gain, 0.0, 1.0) ** (1.0 / sensor.gamma)
    encoded = encoded + rng.normal(0.0, sensor.noise, radiance.shape)
    return np.rint(np.clip(encoded, 0.0, 1.0) * 255.0).astype(np.uint8)
