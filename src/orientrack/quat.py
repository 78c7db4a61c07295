"""Unit quaternions (w, x, y, z), Hamilton product: pure functions on (..., 4) arrays.

Every function broadcasts over leading axes. See :mod:`orientrack.conventions` for frame names.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

_SMALL_ANGLE = 1e-6


def identity(shape: tuple[int, ...] = ()) -> Array:
    """The identity rotation.

    Args:
        shape: leading batch shape.
    Returns:
        (*shape, 4) wxyz, all equal to [1, 0, 0, 0].
    """
    q = np.zeros((*shape, 4))
    q[..., 0] = 1.0
    return q


def normalize(q: ArrayLike) -> Array:
    """Scale to unit norm.

    Args:
        q: (..., 4) nonzero quaternions.
    Returns:
        (..., 4) unit quaternions.
    """
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def canonical(q: ArrayLike) -> Array:
    """Pick the sign with w >= 0 (q and -q are one rotation).

    Args:
        q: (..., 4) wxyz.
    Returns:
        (..., 4) wxyz with non-negative w.
    """
    q = np.asarray(q, dtype=float)
    return np.where(q[..., :1] < 0.0, -q, q)


def conjugate(q: ArrayLike) -> Array:
    """Conjugate, which is the inverse of a unit quaternion: q_b_a = q_a_b*.

    Args:
        q: (..., 4) wxyz.
    Returns:
        (..., 4) wxyz.
    """
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def multiply(q_a_b: ArrayLike, q_b_c: ArrayLike) -> Array:
    """Compose rotations: q_a_c = q_a_b ⊗ q_b_c (the inner frame b cancels).

    Args:
        q_a_b, q_b_c: (..., 4) wxyz quaternions; leading axes broadcast.
    Returns:
        (..., 4) wxyz Hamilton product.
    """
    w1, x1, y1, z1 = np.moveaxis(np.asarray(q_a_b, dtype=float), -1, 0)
    w2, x2, y2, z2 = np.moveaxis(np.asarray(q_b_c, dtype=float), -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def from_rotvec(phi: ArrayLike) -> Array:
    """Exponential map: rotation vector -> unit quaternion, q = [cos(|φ|/2), sin(|φ|/2) φ/|φ|].

    This is exp([0, φ/2]) of the quaternion algebra; a Taylor branch keeps tiny angles exact and NaN-free.

    Args:
        phi: (..., 3) rotation vectors in rad.
    Returns:
        (..., 4) wxyz unit quaternions.
    """
    phi = np.asarray(phi, dtype=float)
    theta2 = np.sum(phi * phi, axis=-1, keepdims=True)
    theta = np.sqrt(theta2)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    # sin(θ/2)/θ ≈ 1/2 - θ²/48 near 0.
    k = np.where(small, 0.5 - theta2 / 48.0, np.sin(0.5 * safe) / safe)
    w = np.where(small, 1.0 - theta2 / 8.0, np.cos(0.5 * safe))
    return np.concatenate([w, k * phi], axis=-1)


def to_rotvec(q: ArrayLike) -> Array:
    """Logarithm map: unit quaternion -> rotation vector of angle in [0, π] (2 × the vector part of log q).

    The sign of q is chosen with w >= 0 so that q and -q give the same vector.

    Args:
        q: (..., 4) wxyz unit quaternions.
    Returns:
        (..., 3) rotation vectors in rad.
    """
    q = canonical(q)
    w = q[..., :1]
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    small = s < _SMALL_ANGLE
    safe_s = np.where(small, 1.0, s)
    # θ = 2 atan2(s, w); θ/s ≈ 2/w (1 - s²/(3w²)) for tiny s (w ≈ 1 there).
    k = np.where(small, 2.0 / np.maximum(w, 0.5) * (1.0 - s * s / 3.0), 2.0 * np.arctan2(safe_s, w) / safe_s)
    return k * v


def rotate(q_a_b: ArrayLike, v_b: ArrayLike) -> Array:
    """Rotate vectors: v_a = q_a_b ⊗ [0, v_b] ⊗ q_a_b*.

    Args:
        q_a_b: (..., 4) wxyz unit quaternions.
        v_b: (..., 3) vectors in frame b; leading axes broadcast.
    Returns:
        (..., 3) vectors in frame a.
    """
    q = np.asarray(q_a_b, dtype=float)
    v = np.asarray(v_b, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def to_matrix(q_a_b: ArrayLike) -> Array:
    """Rotation matrix of a unit quaternion.

    Args:
        q_a_b: (..., 4) wxyz unit quaternions.
    Returns:
        (..., 3, 3) R_a_b.
    """
    w, x, y, z = np.moveaxis(np.asarray(q_a_b, dtype=float), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def from_matrix(R_a_b: ArrayLike) -> Array:
    """Unit quaternion (w >= 0) of a rotation matrix, by Shepperd's method (stable for every angle).

    Args:
        R_a_b: (..., 3, 3) rotation matrices.
    Returns:
        (..., 4) wxyz unit quaternions q_a_b.
    """
    R = np.asarray(R_a_b, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    # Four candidate formulas; each is well conditioned where its pivot is the largest.
    cands = np.stack(
        [
            np.stack(
                [
                    1 + tr,
                    R[..., 2, 1] - R[..., 1, 2],
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 1, 0] - R[..., 0, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 2, 1] - R[..., 1, 2],
                    1 + m00 - m11 - m22,
                    R[..., 0, 1] + R[..., 1, 0],
                    R[..., 0, 2] + R[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 0, 1] + R[..., 1, 0],
                    1 - m00 + m11 - m22,
                    R[..., 1, 2] + R[..., 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 1, 0] - R[..., 0, 1],
                    R[..., 0, 2] + R[..., 2, 0],
                    R[..., 1, 2] + R[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        axis=-2,
    )
    pivots = np.stack([tr, m00, m11, m22], axis=-1)
    best = np.argmax(pivots, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return canonical(normalize(q))


def from_xyzw(q_xyzw: ArrayLike) -> Array:
    """Convert SciPy-order (x, y, z, w) quaternions to wxyz.

    Args:
        q_xyzw: (..., 4).
    Returns:
        (..., 4) wxyz.
    """
    q = np.asarray(q_xyzw, dtype=float)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def to_xyzw(q: ArrayLike) -> Array:
    """Convert wxyz quaternions to SciPy order (x, y, z, w).

    Args:
        q: (..., 4) wxyz.
    Returns:
        (..., 4) xyzw.
    """
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def angle_between(q_a: ArrayLike, q_b: ArrayLike) -> Array:
    """Rotation angle of q_a* ⊗ q_b in [0, π], sign-invariant and accurate near 0 and π.

    Args:
        q_a, q_b: (..., 4) wxyz unit quaternions; leading axes broadcast.
    Returns:
        (...,) angles in rad.
    """
    d = multiply(conjugate(q_a), q_b)
    return 2.0 * np.arctan2(np.linalg.norm(d[..., 1:], axis=-1), np.abs(d[..., 0]))


def slerp(q0: ArrayLike, q1: ArrayLike, tau: ArrayLike) -> Array:
    """Spherical linear interpolation along the shorter arc: q0 ⊗ exp(τ log(q0* ⊗ q1)).

    Args:
        q0, q1: (..., 4) wxyz unit quaternions.
        tau: (...,) interpolation fractions, 0 gives q0 and 1 gives q1.
    Returns:
        (..., 4) wxyz unit quaternions.
    """
    tau = np.asarray(tau, dtype=float)[..., None]
    delta = to_rotvec(multiply(conjugate(q0), q1))
    return multiply(q0, from_rotvec(tau * delta))


def interpolate(t_s: ArrayLike, q: ArrayLike, t_query_s: ArrayLike) -> Array:
    """Slerp a trajectory at query times, held at its first/last sample outside its time span.

    Args:
        t_s: (N,) non-decreasing sample times, s; N >= 1 (at a repeated time the later sample holds).
        q: (N, 4) wxyz unit quaternions at t_s.
        t_query_s: (M,) query times, s.
    Returns:
        (M, 4) wxyz unit quaternions.
    """
    t = np.asarray(t_s, dtype=float)
    qq = np.asarray(q, dtype=float)
    tq = np.clip(np.asarray(t_query_s, dtype=float), t[0], t[-1])
    if len(t) == 1:
        return np.broadcast_to(qq[0], (len(tq), 4)).copy()
    k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
    dt = t[k + 1] - t[k]
    tau = np.where(dt > 0, (tq - t[k]) / np.where(dt > 0, dt, 1.0), 0.0)
    return normalize(slerp(qq[k], qq[k + 1], tau))
