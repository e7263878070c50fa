"""Rigid transforms as 4x4 matrices (numpy), Euler angles and rotation angles.

Names carry their frames: `T_1_from_0` maps view-0 camera points to view-1 camera
points (X1 = R01 X0 + t01), the pose the network predicts (FORMAT.md).
"""

from __future__ import annotations

import numpy as np


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(3, 3) rotation and (3,) translation -> (4, 4) homogeneous transform."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform, without a general matrix inverse."""
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (..., 3) points."""
    return points @ T[:3, :3].T + T[:3, 3]


def relative_pose(R0: np.ndarray, t0: np.ndarray, R1: np.ndarray, t1: np.ndarray) -> np.ndarray:
    """T_1_from_0 from two world-to-camera extrinsics: R01 = R1 R0^T, t01 = t1 - R01 t0."""
    R01 = R1 @ R0.T
    return make_transform(R01, t1 - R01 @ t0)


def is_rotation(R: np.ndarray, atol: float = 1e-4) -> bool:
    """Whether a (3, 3) matrix is a proper rotation (orthonormal, determinant +1), to
    `atol` per entry: what a pose read from a file must hold."""
    return bool(np.allclose(R @ R.T, np.eye(3), atol=atol) and np.linalg.det(R) > 0)


def is_rigid(T: np.ndarray) -> bool:
    """Whether a finite (4, 4) matrix is a rigid transform: a proper rotation (to 1e-4,
    or to what 10 significant digits of its largest entry leave, as a file that keeps
    that many does) and a translation, with [0, 0, 0, 1] below."""
    largest = float(np.abs(T).max())
    atol = max(1e-4, 10.0 ** (np.floor(np.log10(largest)) - 8)) if largest > 0 else 1e-4
    return is_rotation(T[:3, :3], atol) and bool(np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=atol))


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation in degrees, by atan2(||u||, tr - 1) (stable near 0 and 180)."""
    u = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.degrees(np.arctan2(np.linalg.norm(u), np.trace(R) - 1.0)))


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray) -> float:
    """RRE: angle of R_est^T R_gt in degrees."""
    return rotation_angle_deg(R_est.T @ R_gt)


def euler_to_matrix(angles: np.ndarray) -> np.ndarray:
    """R = Rx(theta) Ry(rho) Rz(phi) from angles (theta, rho, phi) in radians; (3,) -> (3, 3)."""
    theta, rho, phi = angles
    cx, sx, cy, sy, cz, sz = (np.cos(theta), np.sin(theta), np.cos(rho), np.sin(rho),
                              np.cos(phi), np.sin(phi))
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """Inverse of `euler_to_matrix`: (3, 3) -> (theta, rho, phi), rho in [-pi/2, pi/2].

    For R = Rx Ry Rz: R[0, 2] = sin(rho), R[1, 2] = -sin(theta) cos(rho),
    R[2, 2] = cos(theta) cos(rho), R[0, 1] = -cos(rho) sin(phi), R[0, 0] = cos(rho) cos(phi).
    """
    rho = np.arcsin(np.clip(R[0, 2], -1.0, 1.0))
    theta = np.arctan2(-R[1, 2], R[2, 2])
    phi = np.arctan2(-R[0, 1], R[0, 0])
    return np.array([theta, rho, phi])


def axis_angle_to_matrix(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues: rotation by `angle_rad` about the (3,) `axis` (normalised here)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    Kx = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * Kx + (1 - np.cos(angle_rad)) * Kx @ Kx


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly from SO(3) (QR of a Gaussian matrix, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R, t) of a camera at `eye` looking at `target` (OpenCV frame).

    The camera's y axis points along -up (image rows go down).
    """
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, -up)
    if np.linalg.norm(x) < 1e-8:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye
