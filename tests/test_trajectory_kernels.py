"""Tests of orientrack.trajectory.kernels: the component-major forms agree with orientrack.quat on every branch."""

from __future__ import annotations

import numpy as np

from orientrack import quat
from orientrack.trajectory import kernels


def _rotvecs(n: int, seed: int) -> np.ndarray:
    """(n, 3) rotation vectors over every branch: tiny, below and above the series cut-offs, and near π."""
    rng = np.random.default_rng(seed)
    axes = rng.standard_normal((n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [
            [0.0, 1e-12, 1e-7],
            rng.uniform(0.0, 0.05, n // 4),  # Exp's and Log's series
            [0.0999, 0.1, 0.1001],  # Exp's cut-off
            rng.uniform(0.05, 3.0, n // 4),
            np.pi - np.array([1e-9, 1e-5, 1e-3]),
        ]
    )
    angles = np.resize(angles, n)
    return axes * angles[:, None]


def test_exp_log_match_quat_on_every_branch():
    phi = _rotvecs(400, 0)
    q = quat.from_rotvec(phi)
    qk = kernels.qexp(np.ascontiguousarray(phi.T))
    np.testing.assert_allclose(qk.T, q, atol=1e-15)
    np.testing.assert_allclose(kernels.qlog(np.ascontiguousarray(q.T)).T, quat.to_rotvec(q), atol=1e-12)
    # Log of -q is the same rotation: the same rotation vector.
    np.testing.assert_allclose(kernels.qlog(np.ascontiguousarray(-q.T)).T, quat.to_rotvec(q), atol=1e-12)


def test_products_and_matrices_match_quat():
    qa = quat.from_rotvec(_rotvecs(200, 1))
    qb = quat.from_rotvec(_rotvecs(200, 2))
    a, b = np.ascontiguousarray(qa.T), np.ascontiguousarray(qb.T)
    np.testing.assert_allclose(kernels.qmul(a, b).T, quat.multiply(qa, qb), atol=1e-15)
    np.testing.assert_allclose(kernels.qconj_mul(a, b).T, quat.multiply(quat.conjugate(qa), qb), atol=1e-15)
    R = quat.to_matrix(qa)
    np.testing.assert_allclose(np.moveaxis(kernels.rotmat(a), -1, 0), R, atol=1e-15)
    np.testing.assert_allclose(
        kernels.gravity_body(a).T, np.swapaxes(R, -1, -2) @ [0.0, 0.0, 1.0], atol=1e-15
    )
    Rb = np.moveaxis(quat.to_matrix(qb), 0, -1)
    np.testing.assert_allclose(
        np.moveaxis(kernels.matmul(kernels.rotmat(a), Rb), -1, 0), R @ quat.to_matrix(qb)
    )
    u, v = _rotvecs(50, 3), _rotvecs(50, 4)
    np.testing.assert_allclose(kernels.cross(u.T, v.T).T, np.cross(u, v), atol=1e-15)
