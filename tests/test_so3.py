"""SO(3) identities: exp/log round trips, Jacobians against finite differences, Euler angles."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from orientrack import so3

SHAPES = [(), (1,), (3, 1, 2)]


def random_rotvecs(shape, seed=0, max_angle=np.pi - 0.1):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(*shape, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return v * rng.uniform(0.0, max_angle, size=(*shape, 1))


@pytest.mark.parametrize("shape", SHAPES)
def test_exp_log_round_trip(shape):
    phi = random_rotvecs(shape)
    np.testing.assert_allclose(so3.log(so3.exp(phi)), phi, atol=1e-10)


@pytest.mark.parametrize("angle", [0.0, 1e-10, 1e-6, 1e-3, np.pi - 1e-7])
def test_exp_log_extreme_angles(angle):
    phi = angle * np.array([0.0, 0.6, 0.8])
    R = so3.exp(phi)
    np.testing.assert_allclose(R, Rotation.from_rotvec(phi).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(so3.angle(R), angle, atol=1e-9)
    np.testing.assert_allclose(so3.exp(so3.log(R)), R, atol=1e-9)


@pytest.mark.parametrize("shape", SHAPES)
def test_hat_vee(shape):
    a, b = random_rotvecs(shape, 1), random_rotvecs(shape, 2)
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", so3.hat(a), b), np.cross(a, b), atol=1e-14)
    np.testing.assert_allclose(so3.vee(so3.hat(a)), a, atol=1e-15)


@pytest.mark.parametrize(
    "phi", [np.array([0.3, -0.2, 0.5]), np.array([1e-8, 0.0, 0.0]), np.array([0.0, 2.5, 1.0])]
)
def test_right_jacobian_matches_finite_differences(phi):
    eps = 1e-6
    Jr = so3.right_jacobian(phi)
    Jfd = np.zeros((3, 3))
    R0 = so3.exp(phi)
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        plus = so3.log(R0.T @ so3.exp(phi + d))
        minus = so3.log(R0.T @ so3.exp(phi - d))
        Jfd[:, k] = (plus - minus) / (2 * eps)
    np.testing.assert_allclose(Jr, Jfd, atol=1e-8)
    np.testing.assert_allclose(so3.right_jacobian_inv(phi) @ Jr, np.eye(3), atol=1e-10)


def test_rpy_round_trip_and_scipy():
    rpy = np.array([[0.1, -0.4, 2.0], [-2.5, 0.3, -1.0]])
    R = so3.from_rpy(rpy)
    np.testing.assert_allclose(so3.to_rpy(R), rpy, atol=1e-12)
    np.testing.assert_allclose(R, Rotation.from_euler("ZYX", rpy[:, ::-1]).as_matrix(), atol=1e-12)


def test_rot_z_and_projection():
    R = so3.rot_z(np.array([0.0, np.pi / 2]))
    np.testing.assert_allclose(R[1] @ np.array([1.0, 0, 0]), [0, 1, 0], atol=1e-15)
    noisy = R[1] + 1e-3 * np.random.default_rng(0).normal(size=(3, 3))
    P = so3.project_to_so3(noisy)
    np.testing.assert_allclose(P @ P.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(P) > 0
    assert so3.angle(P @ R[1].T) < 2e-3
