"""Rotations and rigid transforms.

Conventions (docs/conventions.md): a pose is (R, t); R maps model to world,
t is in micrometres. Euler angles appear only at the edges, as
R = Rz @ Ry @ Rx (paper eq. 9), in degrees for people, radians inside.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "rot_x", "rot_y", "rot_z", "euler_zyx_to_matrix", "matrix_to_euler_zyx",
    "axis_angle_to_matrix", "matrix_to_axis_angle", "is_rotation",
    "transform_points", "nearest_rotation",
]


def rot_x(angle_rad: float) -> np.ndarray:
    """Rotation about the x axis by ``angle_rad`` (right hand)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> np.ndarray:
    """Rotation about the y axis by ``angle_rad`` (right hand)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    """Rotation about the z axis by ``angle_rad`` (right hand)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_zyx_to_matrix(rz_deg: float, ry_deg: float, rx_deg: float) -> np.ndarray:
    """R = Rz(rz) Ry(ry) Rx(rx), angles in degrees (paper eq. 9)."""
    return rot_z(np.radians(rz_deg)) @ rot_y(np.radians(ry_deg)) @ rot_x(np.radians(rx_deg))


def matrix_to_euler_zyx(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`euler_zyx_to_matrix`: (rz, ry, rx) in degrees.

    ry is returned in [-90, 90]; at the gimbal lock (|ry| = 90) rx is set to 0.
    """
    R = np.asarray(R, dtype=float)
    sy = -R[2, 0]
    sy = np.clip(sy, -1.0, 1.0)
    ry = np.arcsin(sy)
    if abs(sy) < 1.0 - 1e-12:
        rz = np.arctan2(R[1, 0], R[0, 0])
        rx = np.arctan2(R[2, 1], R[2, 2])
    else:  # gimbal lock
        rx = 0.0
        rz = np.arctan2(-R[0, 1], R[1, 1])
    return float(np.degrees(rz)), float(np.degrees(ry)), float(np.degrees(rx))


def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (axis * angle, radians) to matrix."""
    rotvec = np.asarray(rotvec, dtype=float)
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-15:
        return np.eye(3)
    k = rotvec / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * (K @ K)


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`axis_angle_to_matrix` (angle in [0, pi])."""
    R = np.asarray(R, dtype=float)
    cos_t = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos_t)
    if theta < 1e-12:
        return np.zeros(3)
    if np.pi - theta < 1e-6:  # near pi: axis from the symmetric part
        M = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(M), 0.0, None))
        i = int(np.argmax(axis))
        axis = M[i] / np.sqrt(M[i, i])
        return axis / np.linalg.norm(axis) * theta
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w / (2.0 * np.sin(theta)) * theta


def is_rotation(R: np.ndarray, atol: float = 1e-6) -> bool:
    """True if ``R`` is a proper rotation (orthonormal, det +1)."""
    R = np.asarray(R, dtype=float)
    return R.shape == (3, 3) and np.allclose(R.T @ R, np.eye(3), atol=atol) \
        and abs(np.linalg.det(R) - 1.0) < atol


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The proper rotation closest to ``M`` in the Frobenius norm (SVD)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def transform_points(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World coordinates R p + t of model points ``points`` (N, 3)."""
    points = np.asarray(points, dtype=float)
    return points @ np.asarray(R, dtype=float).T + np.asarray(t, dtype=float)
