"""Procedural albedo: solid textures evaluated at 3D points of the object's own frame, so
the pattern sticks to the surface in every view."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scanalign.synth.noise import ValueNoise, random_unit_vectors
from scanalign.synth.objects import OBJECT_RADIUS

KINDS = ("uniform", "noise", "stripes", "spots", "checker", "patches")
_WEIGHTS = (0.3, 0.2, 0.12, 0.12, 0.1, 0.16)


@dataclass
class Albedo:
    """A solid texture. base: mean albedo in [0, 1]; contrast: its amplitude; frequency:
    cycles per object radius; axis: (3,) stripe direction."""

    kind: str
    base: float
    contrast: float
    frequency: float
    noise: ValueNoise
    axis: np.ndarray

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """points: (N, 3) object frame, metres. Returns (N,) float32 albedo in [0.02, 1]."""
        u = np.asarray(points, np.float32) / OBJECT_RADIUS
        pattern = getattr(self, f"_{self.kind}")(u)
        return np.clip(self.base + self.contrast * pattern, 0.02, 1.0).astype(np.float32)

    def _uniform(self, u):
        return np.zeros(len(u), np.float32)

    def _noise(self, u):
        return self.noise.fbm(u, self.frequency, 4)

    def _stripes(self, u):
        warp = 0.6 * self.noise.fbm(u, 1.0, 2)
        return np.sign(np.sin(2 * np.pi * self.frequency * (u @ self.axis) + warp)) * 0.5

    def _spots(self, u):
        return np.where(self.noise.fbm(u, self.frequency, 2) > 0.2, 0.8, -0.2)

    def _checker(self, u):
        cells = np.floor(u * self.frequency + 0.3 * self.noise.fbm(u, 1.0, 2)[:, None])
        return (cells.sum(1) % 2 - 0.5).astype(np.float32)

    def _patches(self, u):
        levels = np.round(self.noise.fbm(u, self.frequency * 0.5, 2) * 3)
        return (levels / 3 + 0.1 * self.noise.fbm(u + 5.0, 6.0, 2)).astype(np.float32)


def random_albedo(rng: np.random.Generator) -> Albedo:
    """An albedo of a random kind; uniform albedo (untextured objects) is the most common."""
    kind = KINDS[rng.choice(len(KINDS), p=_WEIGHTS)]
    return Albedo(
        kind=kind,
        base=float(rng.uniform(0.35, 0.8)),
        contrast=float(rng.uniform(0.15, 0.45)),
        frequency=float(rng.uniform(1.0, 4.0)),
        noise=ValueNoise(rng, 16),
        axis=random_unit_vectors(rng, 1)[0].astype(np.float32),
    )
