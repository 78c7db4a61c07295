"""Rotation matrices and rotation vectors: pure functions on (..., 3) / (..., 3, 3) arrays.

Right perturbations throughout: R ⊕ δ = R exp(δ^). See :mod:`orientrack.conventions`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack import quat

Array = NDArray[np.float64]

_SMALL_ANGLE = 1e-5


def hat(v: ArrayLike) -> Array:
    """Skew-symmetric matrix: hat(a) @ b = a × b.

    Args:
        v: (..., 3).
    Returns:
        (..., 3, 3).
    """
    x, y, z = np.moveaxis(np.asarray(v, dtype=float), -1, 0)
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)],
        axis=-2,
    )


def vee(S: ArrayLike) -> Array:
    """Inverse of :func:`hat` (uses the antisymmetric part).

    Args:
        S: (..., 3, 3).
    Returns:
        (..., 3).
    """
    S = np.asarray(S, dtype=float)
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], -1
    )


def exp(phi: ArrayLike) -> Array:
    """Rodrigues' formula: rotation vector -> rotation matrix.

    Args:
        phi: (..., 3) rotation vectors in rad.
    Returns:
        (..., 3, 3) rotation matrices.
    """
    return quat.to_matrix(quat.from_rotvec(phi))


def log(R: ArrayLike) -> Array:
    """Rotation matrix -> rotation vector with angle in [0, π]; stable near 0 and π.

    Args:
        R: (..., 3, 3) rotation matrices.
    Returns:
        (..., 3) rotation vectors in rad.
    """
    return quat.to_rotvec(quat.from_matrix(R))


def angle(R: ArrayLike) -> Array:
    """Rotation angle θ = arccos((tr R - 1)/2) in [0, π], computed via atan2 so it is accurate near 0 and π.

    Args:
        R: (..., 3, 3) rotation matrices.
    Returns:
        (...,) angles in rad.
    """
    R = np.asarray(R, dtype=float)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    s = 0.5 * np.linalg.norm(vee(R) * 2.0, axis=-1)
    return np.arctan2(s, c)


def _jacobian_coeffs(theta: Array) -> tuple[Array, Array]:
    small = theta < _SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (t - np.sin(t)) / t**3)
    return a, b


def right_jacobian(phi: ArrayLike) -> Array:
    """Right Jacobian J_r(φ): exp(φ + δ) ≈ exp(φ) exp(J_r(φ) δ).

    J_r = I - (1 - cos θ)/θ² φ^ + (θ - sin θ)/θ³ φ^² (Barfoot, State Estimation for Robotics, eq. 7.87
    with φ -> -φ).

    Args:
        phi: (..., 3) rotation vectors in rad.
    Returns:
        (..., 3, 3).
    """
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    a, b = _jacobian_coeffs(theta)
    P = hat(phi)
    return np.eye(3) - a[..., None, None] * P + b[..., None, None] * (P @ P)


def right_jacobian_inv(phi: ArrayLike) -> Array:
    """Inverse right Jacobian: log(exp(φ) exp(δ)) ≈ φ + J_r^{-1}(φ) δ.

    J_r^{-1} = I + φ^/2 + (1/θ² - (1 + cos θ)/(2 θ sin θ)) φ^²; valid for θ < π.

    Args:
        phi: (..., 3) rotation vectors in rad, angle below π.
    Returns:
        (..., 3, 3).
    """
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < _SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    c = np.where(small, 1.0 / 12.0 + theta**2 / 720.0, 1.0 / t**2 - (1.0 + np.cos(t)) / (2.0 * t * np.sin(t)))
    P = hat(phi)
    return np.eye(3) + 0.5 * P + c[..., None, None] * (P @ P)


def rot_z(yaw_rad: ArrayLike) -> Array:
    """Rotation about z.

    Args:
        yaw_rad: (...,) angles in rad.
    Returns:
        (..., 3, 3).
    """
    y = np.asarray(yaw_rad, dtype=float)
    c, s = np.cos(y), np.sin(y)
    o, i = np.zeros_like(y), np.ones_like(y)
    return np.stack([np.stack([c, -s, o], -1), np.stack([s, c, o], -1), np.stack([o, o, i], -1)], -2)


def to_rpy(R_world_body: ArrayLike) -> Array:
    """Roll, pitch, yaw (intrinsic z-y'-x'', R = Rz(yaw) Ry(pitch) Rx(roll)), for plots and tables.

    Args:
        R_world_body: (..., 3, 3).
    Returns:
        (..., 3) [roll, pitch, yaw] in rad; pitch in [-π/2, π/2].
    """
    R = np.asarray(R_world_body, dtype=float)
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def from_rpy(rpy_rad: ArrayLike) -> Array:
    """Inverse of :func:`to_rpy`.

    Args:
        rpy_rad: (..., 3) [roll, pitch, yaw] in rad.
    Returns:
        (..., 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll).
    """
    r, p, y = np.moveaxis(np.asarray(rpy_rad, dtype=float), -1, 0)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        axis=-2,
    )


def project_to_so3(M: ArrayLike) -> Array:
    """Nearest rotation matrix (Frobenius norm) via SVD, det fixed to +1.

    Args:
        M: (..., 3, 3).
    Returns:
        (..., 3, 3) rotation matrices.
    """
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones(U.shape[:-1])
    D[..., -1] = d
    return (U * D[..., None, :]) @ Vt
