"""Seeded 3D value noise: the one source of procedural detail (shapes, textures, skies)."""

from __future__ import annotations

import numpy as np


class ValueNoise:
    """Periodic smooth value noise on a random lattice, evaluated at arbitrary 3D points.

    One lattice of `size`^3 random values in [0, 1]; octaves of `fbm` read it at
    shifted, scaled coordinates, so one table serves every frequency.
    """

    def __init__(self, rng: np.random.Generator, size: int = 32):
        self.size = size
        self.table = rng.random((size, size, size)).astype(np.float32)
        self.offsets = rng.uniform(0, size, (8, 3)).astype(np.float32)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """points: (N, 3) in lattice units. Returns (N,) float32 in [0, 1]."""
        p = np.asarray(points, np.float32)
        base = np.floor(p)
        frac = p - base
        w = frac * frac * (3.0 - 2.0 * frac)  # smoothstep: C1 across lattice cells
        n = self.size
        i0 = base.astype(np.int64) % n
        i1 = (i0 + 1) % n
        flat = self.table.ravel()
        # flat indices of the 8 cell corners: ((x n) + y) n + z
        x0, x1 = i0[:, 0] * (n * n), i1[:, 0] * (n * n)
        y0, y1 = i0[:, 1] * n, i1[:, 1] * n
        z0, z1 = i0[:, 2], i1[:, 2]
        wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
        c00 = flat[x0 + y0 + z0] * (1 - wz) + flat[x0 + y0 + z1] * wz
        c01 = flat[x0 + y1 + z0] * (1 - wz) + flat[x0 + y1 + z1] * wz
        c10 = flat[x1 + y0 + z0] * (1 - wz) + flat[x1 + y0 + z1] * wz
        c11 = flat[x1 + y1 + z0] * (1 - wz) + flat[x1 + y1 + z1] * wz
        return (c00 * (1 - wy) + c01 * wy) * (1 - wx) + (c10 * (1 - wy) + c11 * wy) * wx

    def fbm(self, points: np.ndarray, frequency: float, octaves: int = 4,
            gain: float = 0.5) -> np.ndarray:
        """Fractal sum of `octaves` noise layers; (N, 3) -> (N,) float32 in about [-1, 1]."""
        p = np.asarray(points, np.float32) * frequency
        total = np.zeros(len(p), np.float32)
        amplitude, norm = 1.0, 0.0
        for octave in range(octaves):
            total += amplitude * (self(p * (2.0**octave) + self.offsets[octave % 8]) * 2.0 - 1.0)
            norm += amplitude
            amplitude *= gain
        return total / norm


def random_unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) directions uniform on the sphere."""
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)
