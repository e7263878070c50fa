"""Random placement of a pair: object orientation, the two cameras and the light(s)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scanalign.errors import InputError
from scanalign.geometry.transforms import axis_angle_to_matrix, look_at, random_rotation
from scanalign.synth.noise import random_unit_vectors
from scanalign.synth.objects import OBJECT_RADIUS

UP = np.array([0.0, 0.0, 1.0])
"""The world's vertical: the turntable axis."""

LIGHT_MODES = ("consistent", "inconsistent", "mixed")


@dataclass(frozen=True)
class PairOptions:
    """How pairs are drawn. width, height: pixels; min_angle, max_angle: degrees of the
    rotation about the object between the views; turntable: probability that the
    rotation axis is the vertical (else a random axis); light: a LIGHT_MODES entry;
    fill: range of the fraction of the image height the object's bounding sphere spans."""

    width: int = 160
    height: int = 128
    min_angle: float = 10.0
    max_angle: float = 60.0
    turntable: float = 0.5
    light: str = "consistent"
    fill: tuple[float, float] = (0.8, 1.2)

    def __post_init__(self):
        if self.light not in LIGHT_MODES:
            raise InputError(f"unknown light mode '{self.light}' (use {', '.join(LIGHT_MODES)})")
        if self.width < 8 or self.height < 8:
            raise InputError(f"image size {self.width}x{self.height} is too small (8x8 at least)")
        if not 0 <= self.min_angle <= self.max_angle <= 180:
            raise InputError(f"angle range {self.min_angle}..{self.max_angle} must satisfy "
                             "0 <= min <= max <= 180 degrees")
        if not 0 <= self.turntable <= 1:
            raise InputError(f"turntable axis probability {self.turntable}: must be in [0, 1]")


@dataclass(frozen=True)
class Camera:
    """K: (3, 3) intrinsics; R, t: world-to-camera (X_cam = R X_world + t), metres."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    @property
    def centre(self) -> np.ndarray:
        """(3,) camera centre in the world, -R^T t."""
        return -self.R.T @ self.t


@dataclass(frozen=True)
class PairSetup:
    """One drawn pair. R_world_from_object: (3, 3) the object's orientation (object at
    the origin); lights: world positions (3,) for views 0 and 1; angle: degrees;
    axis: (3,) world rotation axis of view 1 about the object; light_motion: 'fixed'
    (consistent), 'rig' (moves with the cameras) or 'random'."""

    R_world_from_object: np.ndarray
    cameras: tuple[Camera, Camera]
    lights: tuple[np.ndarray, np.ndarray]
    angle: float
    axis: np.ndarray
    light_mode: str
    light_motion: str


def intrinsics(width: int, height: int) -> np.ndarray:
    """(3, 3) pinhole K: focal 1.2 x width (a 45-degree horizontal field), centred."""
    f = 1.2 * width
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def sample_pair(rng: np.random.Generator, options: PairOptions) -> PairSetup:
    """Draw object orientation, view 0, the rotation to view 1 and the light."""
    K = intrinsics(options.width, options.height)
    fill = rng.uniform(*options.fill)
    distance = OBJECT_RADIUS * K[1, 1] / (fill * options.height / 2)
    camera0 = _camera_towards_object(rng, K, options, distance)
    if rng.random() < options.turntable:
        axis = UP.copy()
    else:
        axis = random_unit_vectors(rng, 1)[0]
    angle = rng.uniform(options.min_angle, options.max_angle) * rng.choice([-1.0, 1.0])
    rotation = axis_angle_to_matrix(axis, np.radians(angle))
    # The camera rig turns about the object (equivalently the object turns on a
    # turntable); a few millimetres of extra shift make the translation non-trivial.
    R1 = camera0.R @ rotation.T
    t1 = camera0.t * rng.uniform(0.93, 1.07) + rng.normal(0, 0.004, 3)
    camera1 = Camera(K, R1, t1, options.width, options.height)
    light_mode = options.light
    if light_mode == "mixed":
        light_mode = "consistent" if rng.random() < 0.5 else "inconsistent"
    lights, motion = _lights(rng, light_mode, camera0, camera1, rotation, distance)
    return PairSetup(random_rotation(rng), (camera0, camera1), lights, float(abs(angle)),
                     axis, light_mode, motion)


def _camera_towards_object(rng, K, options: PairOptions, distance: float) -> Camera:
    direction = random_unit_vectors(rng, 1)[0]
    target = rng.normal(0, 0.08 * OBJECT_RADIUS, 3)
    R, _ = look_at(direction * distance, target, UP)
    roll = axis_angle_to_matrix(np.array([0, 0, 1.0]), np.radians(rng.uniform(-15, 15)))
    R = roll @ R
    return Camera(K, R, -R @ (direction * distance), options.width, options.height)


def _light_near(rng, direction: np.ndarray, distance: float, spread_deg: float) -> np.ndarray:
    """A light position about `direction` (unit), turned by up to `spread_deg` at random."""
    turn = axis_angle_to_matrix(random_unit_vectors(rng, 1)[0],
                                np.radians(rng.uniform(0, spread_deg)))
    return turn @ direction * distance * rng.uniform(0.8, 2.0)


def _lights(rng, mode: str, camera0: Camera, camera1: Camera, rotation: np.ndarray,
            distance: float) -> tuple[tuple[np.ndarray, np.ndarray], str]:
    c0, c1 = camera0.centre, camera1.centre
    if mode == "consistent":
        # near the middle of the two cameras, so both views see the lit side
        middle = c0 / np.linalg.norm(c0) + c1 / np.linalg.norm(c1)
        light = _light_near(rng, middle / np.linalg.norm(middle), distance, 45)
        return (light, light.copy()), "fixed"
    light0 = _light_near(rng, c0 / np.linalg.norm(c0), distance, 60)
    if rng.random() < 0.5:
        return (light0, rotation @ light0), "rig"
    light1 = _light_near(rng, c1 / np.linalg.norm(c1), distance, 60)
    return (light0, light1), "random"
