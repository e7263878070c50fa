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
        i0 = base.astype(np.int64) % self.size
        i1 = (i0 + 1) % self.size
        out = np.zeros(len(p), np.float32)
        for cx in (0, 1):
            ix, wx = (i1[:, 0], w[:, 0]) if cx else (i0[:, 0], 1 - w[:, 0])
            for cy in (0, 1):
                iy, wy = (i1[:, 1], w[:, 1]) if cy else (i0[:, 1], 1 - w[:, 1])
                for cz in (0, 1):
                    iz, wz = (i1[:, 2], w[:, 2]) if cz else (i0[:, 2], 1 - w[:, 2])
                    out += self.table[ix, iy, iz] * (wx * wy * wz)
        return out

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
