"""Component-major quaternion and 3x3 kernels of the Gauss-Newton solvers.

Quaternions are (4, N) arrays of rows w, x, y, z; vectors (3, N); 3x3 blocks (3, 3, N): NumPy's inner loops then
run over N rather than over axes of length 3 (several times faster than the batched (N, 4) forms of
:mod:`orientrack.quat`, which they agree with; tests check that).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def qmul(a: Array, b: Array) -> Array:
    """a ⊗ b for (4, N) quaternions (as quat.multiply)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[0] = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    out[1] = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
    out[2] = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
    out[3] = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
    return out


def qconj_mul(a: Array, b: Array) -> Array:
    """a* ⊗ b without forming a*."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[0] = w1 * w2 + x1 * x2 + y1 * y2 + z1 * z2
    out[1] = w1 * x2 - x1 * w2 - y1 * z2 + z1 * y2
    out[2] = w1 * y2 + x1 * z2 - y1 * w2 - z1 * x2
    out[3] = w1 * z2 - x1 * y2 + y1 * x2 - z1 * w2
    return out


_EXP_SERIES_BELOW = 0.1  # rad; below, Exp uses the Taylor series of cos(θ/2) and sin(θ/2)/θ (error < 1e-16)


def qexp(phi: Array) -> Array:
    """Rotation vectors (3, N) -> unit quaternions (4, N) (as quat.from_rotvec)."""
    theta2 = np.einsum("in,in->n", phi, phi)
    out = np.empty((4, phi.shape[1]))
    # Gyro steps and solver updates are almost all small: polynomials instead of sqrt, sin and cos.
    out[0] = 1.0 - theta2 * (1 / 8 - theta2 * (1 / 384 - theta2 * (1 / 46080 - theta2 * (1 / 10321920))))
    k = 0.5 - theta2 * (1 / 48 - theta2 * (1 / 3840 - theta2 * (1 / 645120 - theta2 * (1 / 371589120))))
    big = theta2 >= _EXP_SERIES_BELOW**2
    if np.any(big):
        theta = np.sqrt(theta2[big])
        out[0, big] = np.cos(0.5 * theta)
        k[big] = np.sin(0.5 * theta) / theta
    np.multiply(k, phi, out=out[1:])
    return out


_LOG_SERIES_BELOW = 0.03  # |v|/|w| below which Log uses the series of atan(x)/x (error < 1e-16)


def qlog(q: Array) -> Array:
    """Unit quaternions (4, N) -> rotation vectors (3, N), angle in [0, π] (as quat.to_rotvec)."""
    w = q[0]
    v = q[1:]
    s2 = np.einsum("in,in->n", v, v)
    # Residual rotations are almost all tiny: 2 atan(x)/x / w with x = |v|/|w| from its series (no atan2).
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_w = 1.0 / w
        x2 = s2 * inv_w * inv_w
        k = (2.0 * inv_w) * (1.0 - x2 * (1 / 3 - x2 * (1 / 5 - x2 * (1 / 7 - x2 / 9))))
    big = ~(x2 < _LOG_SERIES_BELOW**2)
    if np.any(big):
        s = np.sqrt(s2[big])
        wb = w[big]
        aw = np.abs(wb)
        small = s < 1e-6
        safe = np.where(small, 1.0, s)
        kb = np.where(
            small, 2.0 / np.maximum(aw, 0.5) * (1.0 - s * s / 3.0), 2.0 * np.arctan2(safe, aw) / safe
        )
        k[big] = np.where(wb < 0.0, -kb, kb)
    return k * v


def gravity_body(q: Array) -> Array:
    """R^T e_z for unit quaternions (4, N): (3, N)."""
    w, x, y, z = q
    return np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])


def rotmat(q: Array) -> Array:
    """(3, 3, N) rotation matrices of (4, N) unit quaternions (as quat.to_matrix)."""
    w, x, y, z = q
    R = np.empty((3, 3, q.shape[1]))
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    R[0, 0] = 1 - 2 * (yy + zz)
    R[0, 1] = 2 * (xy - wz)
    R[0, 2] = 2 * (xz + wy)
    R[1, 0] = 2 * (xy + wz)
    R[1, 1] = 1 - 2 * (xx + zz)
    R[1, 2] = 2 * (yz - wx)
    R[2, 0] = 2 * (xz - wy)
    R[2, 1] = 2 * (yz + wx)
    R[2, 2] = 1 - 2 * (xx + yy)
    return R


def cross(a: Array, b: Array) -> Array:
    """a × b for (3, N) vectors."""
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def matmul(a: Array, b: Array) -> Array:
    """a @ b for (3, 3, N) blocks."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
    return out
