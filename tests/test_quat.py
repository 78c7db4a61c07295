"""Quaternion identities over batch shapes, agreement with SciPy, and the Taylor branches."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from orientrack import quat

SHAPES = [(), (1,), (3, 1, 2)]


def random_quats(shape, seed=0):
    n = int(np.prod(shape)) if shape else 1
    q = quat.from_xyzw(Rotation.random(n, random_state=seed).as_quat())
    return q.reshape(*shape, 4)


@pytest.mark.parametrize("shape", SHAPES)
def test_rotvec_round_trip(shape):
    q = random_quats(shape)
    np.testing.assert_allclose(
        quat.canonical(quat.from_rotvec(quat.to_rotvec(q))), quat.canonical(q), atol=1e-12
    )


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 1e-6, 1e-3, np.pi - 1e-6, np.pi])
def test_rotvec_extreme_angles(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    phi = angle * axis
    q = quat.from_rotvec(phi)
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-15)
    back = quat.to_rotvec(q)
    if angle < np.pi - 1e-3:
        np.testing.assert_allclose(back, phi, atol=1e-13)
    else:  # near π the axis may flip sign; the rotation must be the same
        np.testing.assert_allclose(quat.angle_between(quat.from_rotvec(back), q), 0.0, atol=1e-7)
    np.testing.assert_allclose(quat.to_matrix(q), Rotation.from_rotvec(phi).as_matrix(), atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_q_and_minus_q_are_one_rotation(shape):
    q = random_quats(shape, 1)
    np.testing.assert_allclose(quat.to_matrix(q), quat.to_matrix(-q), atol=1e-15)
    np.testing.assert_allclose(quat.to_rotvec(q), quat.to_rotvec(-q), atol=1e-12)
    np.testing.assert_allclose(quat.angle_between(q, -q), 0.0, atol=1e-7)


@pytest.mark.parametrize("shape", SHAPES)
def test_agrees_with_scipy(shape):
    q1, q2 = random_quats(shape, 2), random_quats(shape, 3)
    r1 = Rotation.from_quat(quat.to_xyzw(q1).reshape(-1, 4))
    r2 = Rotation.from_quat(quat.to_xyzw(q2).reshape(-1, 4))
    prod = quat.multiply(q1, q2).reshape(-1, 4)
    np.testing.assert_allclose(quat.to_matrix(prod), (r1 * r2).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(quat.to_matrix(q1).reshape(-1, 3, 3), r1.as_matrix(), atol=1e-12)
    v = np.random.default_rng(0).normal(size=(*shape, 3))
    np.testing.assert_allclose(quat.rotate(q1, v).reshape(-1, 3), r1.apply(v.reshape(-1, 3)), atol=1e-12)
    np.testing.assert_allclose(quat.to_rotvec(q1).reshape(-1, 3), r1.as_rotvec(), atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_matrix_round_trip(shape):
    q = random_quats(shape, 4)
    np.testing.assert_allclose(quat.from_matrix(quat.to_matrix(q)), quat.canonical(q), atol=1e-12)


def test_from_matrix_near_pi_is_stable():
    for axis in np.eye(3):
        R = Rotation.from_rotvec(np.pi * axis).as_matrix()
        q = quat.from_matrix(R)
        np.testing.assert_allclose(quat.to_matrix(q), R, atol=1e-12)


def test_conjugate_is_inverse_and_identity():
    q = random_quats((5,), 5)
    np.testing.assert_allclose(quat.multiply(q, quat.conjugate(q)), quat.identity((5,)), atol=1e-15)
    np.testing.assert_allclose(quat.multiply(quat.identity(), q), q, atol=1e-15)


def test_xyzw_converters_are_inverse():
    q = random_quats((4,), 6)
    np.testing.assert_array_equal(quat.from_xyzw(quat.to_xyzw(q)), q)


def test_slerp_end_points_and_midpoint():
    q0, q1 = random_quats((3,), 7), random_quats((3,), 8)
    np.testing.assert_allclose(quat.angle_between(quat.slerp(q0, q1, 0.0), q0), 0.0, atol=1e-7)
    np.testing.assert_allclose(quat.angle_between(quat.slerp(q0, q1, 1.0), q1), 0.0, atol=1e-7)
    mid = quat.slerp(q0, q1, 0.5)
    np.testing.assert_allclose(quat.angle_between(q0, mid), quat.angle_between(mid, q1), atol=1e-10)
    np.testing.assert_allclose(2 * quat.angle_between(q0, mid), quat.angle_between(q0, q1), atol=1e-10)


def test_angle_between_is_accurate_for_tiny_angles():
    q = quat.from_rotvec(np.array([1e-9, 0.0, 0.0]))
    np.testing.assert_allclose(quat.angle_between(quat.identity(), q), 1e-9, rtol=1e-6)


def test_interpolate_hits_samples_midpoints_and_clamps():
    t = np.array([0.0, 1.0, 1.0, 3.0])
    q = random_quats((4,), 9)
    out = quat.interpolate(t, q, np.array([-1.0, 0.0, 0.5, 1.0, 2.0, 3.0, 5.0]))
    np.testing.assert_allclose(quat.angle_between(out[[0, 1]], q[0]), 0.0, atol=1e-7)
    np.testing.assert_allclose(quat.angle_between(out[2], quat.slerp(q[0], q[1], 0.5)), 0.0, atol=1e-7)
    np.testing.assert_allclose(quat.angle_between(out[4], quat.slerp(q[2], q[3], 0.5)), 0.0, atol=1e-7)
    np.testing.assert_allclose(quat.angle_between(out[[5, 6]], q[3]), 0.0, atol=1e-7)
    np.testing.assert_allclose(quat.interpolate(t[:1], q[:1], np.array([2.0, -2.0])), q[[0, 0]])
