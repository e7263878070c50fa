"""Backgrounds at infinity: an intensity per viewing direction, with no depth (as a depth
sensor sees a far background). A library of seeded spherical backgrounds plus plain dark
ones, as many scanners deliver.

Library backgrounds are baked once per process into equirectangular panoramas and
looked up per pixel, which costs far less than evaluating their noise per pixel.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from scanalign.geometry.transforms import random_rotation
from scanalign.synth.noise import ValueNoise, random_unit_vectors

NUM_BACKGROUNDS = 80
DARK_PROBABILITY = 0.25
PANORAMA_SIZE = (256, 512)
"""(rows, columns) of a baked panorama: 0.7 degrees a texel, a slightly defocused
background at 160x128 and 320x256."""
_LIBRARY_SEED = 7_000_000


@dataclass(frozen=True)
class Background:
    """panorama: (rows, cols) float32 equirectangular intensity in [0, 1] (rows: polar
    angle from +z, cols: azimuth), or None for a plain background of intensity `level`;
    rotation: (3, 3) applied to world directions before the lookup."""

    panorama: np.ndarray | None
    level: float
    rotation: np.ndarray

    def __call__(self, dirs: np.ndarray) -> np.ndarray:
        """dirs: (N, 3) unit world directions. Returns (N,) float32 linear intensity."""
        if self.panorama is None:
            return np.full(len(dirs), self.level, np.float32)
        d = np.asarray(dirs, np.float64) @ self.rotation.T
        rows, cols = self.panorama.shape
        polar = np.arccos(np.clip(d[:, 2], -1, 1)) / np.pi * (rows - 1)
        azimuth = (np.arctan2(d[:, 1], d[:, 0]) / (2 * np.pi) % 1.0) * cols
        r0 = np.minimum(polar.astype(np.int64), rows - 2)
        c0 = azimuth.astype(np.int64) % cols
        c1 = (c0 + 1) % cols
        fr, fc = polar - r0, azimuth - np.floor(azimuth)
        p = self.panorama
        top = p[r0, c0] * (1 - fc) + p[r0, c1] * fc
        bottom = p[r0 + 1, c0] * (1 - fc) + p[r0 + 1, c1] * fc
        return (top * (1 - fr) + bottom * fr).astype(np.float32)


def _pattern(index: int, dirs: np.ndarray) -> np.ndarray:
    """Library background `index` evaluated at unit directions (N, 3): a gradient,
    noise clouds, warped stripes and bright or dark caps (lamps, windows, furniture
    seen from afar). Returns (N,) in [0, 1]."""
    rng = np.random.default_rng(_LIBRARY_SEED + index)
    noise = ValueNoise(rng, 32)
    out = rng.uniform(0.05, 0.6) + dirs @ (random_unit_vectors(rng, 1)[0] * rng.uniform(0, 0.3))
    out += rng.uniform(0.0, 0.35) * noise.fbm(dirs, rng.uniform(1.0, 6.0), 5)
    stripes = rng.choice([0.0, rng.uniform(0.05, 0.2)])
    warp = noise.fbm(dirs + 3.0, 1.0, 2)
    out += stripes * np.sin(rng.uniform(5.0, 40.0) * (dirs[:, 0] + 0.5 * warp))
    for _ in range(rng.integers(0, 7)):
        centre, radius, level = random_unit_vectors(rng, 1)[0], rng.uniform(0.05, 0.5), rng.random()
        out = np.where(dirs @ centre > np.cos(radius), level + 0.1 * out, out)
    return np.clip(out, 0.0, 1.0)


@functools.lru_cache(maxsize=NUM_BACKGROUNDS)
def panorama(index: int) -> np.ndarray:
    """(rows, cols) float32 baked equirectangular panorama of library background `index`."""
    rows, cols = PANORAMA_SIZE
    polar = np.linspace(0, np.pi, rows)[:, None]
    azimuth = np.arange(cols)[None, :] / cols * 2 * np.pi
    dirs = np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth),
                     np.cos(polar) + 0 * azimuth], -1).reshape(-1, 3)
    return _pattern(index, dirs).reshape(rows, cols).astype(np.float32)


def library_background(index: int, rotation: np.ndarray | None = None) -> Background:
    """Background number `index` of the library (0 .. NUM_BACKGROUNDS - 1)."""
    return Background(panorama(index), 0.0, np.eye(3) if rotation is None else rotation)


def dark_background(level: float) -> Background:
    """A plain background of one low intensity (a scanner's black backdrop)."""
    return Background(None, level, np.eye(3))


def random_background(rng: np.random.Generator) -> tuple[Background, str]:
    """A plain dark background or a randomly oriented library one; with its name."""
    if rng.random() < DARK_PROBABILITY:
        return dark_background(float(rng.uniform(0.0, 0.06))), "dark"
    index = int(rng.integers(NUM_BACKGROUNDS))
    return library_background(index, random_rotation(rng)), f"sphere-{index:02d}"
