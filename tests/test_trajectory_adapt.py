"""Tests of the noise-level options of the specific-force model: the re-estimation of orientrack.trajectory.adapt
(exact redundancies against a dense inverse, recovery of known gyro and accelerometer noise levels from
deliberately wrong starting values) and the velocity residual's σ growing with the step's specific-force change
(inertial.step_change_weights)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from orientrack import quat, synth
from orientrack.data import ImuSamples
from orientrack.errors import OrientrackError
from orientrack.trajectory import SolverOptions, adapt, inertial, solve
from orientrack.trajectory import gauss_newton as gn

RATE_HZ = 100.0
GYRO_SIGMA = 0.004  # rad/s per sample
ACC_SIGMA = 0.01  # g per axis and sample


def _recording(T: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A tumbling body without linear acceleration: t (T,), noisy gyro (T, 3), noisy accelerometer (T, 3)."""
    t = np.arange(T) / RATE_HZ
    q = synth.true_trajectory(t, synth.SynthConfig(duration_s=t[-1], static_s=0.0), np.random.default_rng(1))
    rng = np.random.default_rng(seed)
    omega = synth.body_rates(t, q) + GYRO_SIGMA * rng.normal(size=(T, 3))
    acc = quat.rotate(quat.conjugate(q), np.array([0.0, 0.0, 1.0])) + ACC_SIGMA * rng.normal(size=(T, 3))
    return t, omega, acc


def _options(**extra) -> SolverOptions:
    """White-noise weights, 3x too large on purpose, and the specific-force model."""
    return SolverOptions(
        gyro_noise_rad_s=3 * GYRO_SIGMA,
        acc_noise_g=3 * ACC_SIGMA,
        acc_magnitude_sigma=None,
        robust_loss=None,
        rest_detection=False,
        velocity_prior_m_s=0.1,
        **extra,
    )


def test_known_noise_levels_are_recovered():
    t, omega, acc = _recording(6000)
    result = solve(ImuSamples(t, omega, acc), "gn", _options(adapt_noise=1))
    assert result.noise_sigma_factor is not None
    sigma_gyro = 3 * GYRO_SIGMA * result.noise_sigma_factor[0]
    sigma_acc = 3 * ACC_SIGMA * result.noise_sigma_factor[1]
    assert sigma_gyro == pytest.approx(GYRO_SIGMA, rel=0.1)
    assert sigma_acc == pytest.approx(ACC_SIGMA, rel=0.1)
    off = solve(ImuSamples(t, omega, acc), "gn", _options())
    assert off.noise_sigma_factor is None
    assert result.iterations > off.iterations  # the re-solve ran


@pytest.mark.parametrize("estimate_bias", [True, False])
def test_redundancies_match_a_dense_inverse(estimate_bias):
    T = 40
    t, omega, acc = _recording(T, seed=5)
    options = _options(estimate_bias=estimate_bias)
    p, q0, _, _ = gn.build_problem(t, omega, acc, options, None)
    term = inertial.build_term(t, acc, options, None)
    fields = inertial.levenberg_marquardt(p, term, q0, options)
    scales = adapt.noise_scales(p, term, fields)

    ctx, x = adapt._context(p, term, fields)

    def dense() -> np.ndarray:
        ev, r, R, _ = inertial.evaluate(ctx, x)
        A, U, C, D = adapt._blocks(inertial.linearize(ctx, x, ev, r, R))
        M = A.shape[1]
        k = 0 if C is None else C.shape[2]
        H = np.zeros((T * M + k, T * M + k))
        for s in range(T):
            H[s * M : (s + 1) * M, s * M : (s + 1) * M] = A[s]
            if s < T - 1:
                H[s * M : (s + 1) * M, (s + 1) * M : (s + 2) * M] = U[s]
                H[(s + 1) * M : (s + 2) * M, s * M : (s + 1) * M] = U[s].T
        if C is not None and D is not None:
            H[: T * M, T * M :] = C.reshape(T * M, k)
            H[T * M :, : T * M] = C.reshape(T * M, k).T
            H[T * M :, T * M :] = D
        return H

    H = dense()
    for i, family in enumerate(adapt.FAMILIES):
        with adapt._without(p, term, family):
            H_k = H - dense()
        expected = scales.count[i] - np.trace(np.linalg.solve(H, H_k))
        assert scales.redundancy[i] == pytest.approx(max(expected, 1.0), rel=1e-6, abs=1e-6)
    # The family traces and the priors' share add up to the number of states.
    assert np.sum(scales.count - scales.redundancy) <= H.shape[0] + 1e-6


def test_selected_inverse_blocks():
    rng = np.random.default_rng(0)
    T, M = 7, 3
    A = np.stack([np.eye(M) * 4 + 0.1 * (lambda a: a + a.T)(rng.normal(size=(M, M))) for _ in range(T)])
    U = 0.5 * rng.normal(size=(T - 1, M, M))
    H = np.zeros((T * M, T * M))
    for s in range(T):
        H[s * M : (s + 1) * M, s * M : (s + 1) * M] = A[s]
        if s < T - 1:
            H[s * M : (s + 1) * M, (s + 1) * M : (s + 2) * M] = U[s]
            H[(s + 1) * M : (s + 2) * M, s * M : (s + 1) * M] = U[s].T
    inv = np.linalg.inv(H)
    diag, upper = adapt._selected_inverse(A, U)
    for s in range(T):
        np.testing.assert_allclose(diag[s], inv[s * M : (s + 1) * M, s * M : (s + 1) * M], atol=1e-12)
        if s < T - 1:
            np.testing.assert_allclose(
                upper[s], inv[s * M : (s + 1) * M, (s + 1) * M : (s + 2) * M], atol=1e-12
            )


def test_adapt_noise_option_checks():
    t, omega, acc = _recording(200)
    imu = ImuSamples(t, omega, acc)
    with pytest.raises(OrientrackError, match="adapt_noise"):
        solve(imu, "gn", _options(adapt_noise=-1))
    with pytest.raises(OrientrackError, match="adapt_noise with the specific-force model"):
        solve(imu, "gn", replace(_options(adapt_noise=1), velocity_prior_m_s=None))
    with pytest.raises(OrientrackError, match="adapt_noise with the specific-force model"):
        solve(imu, "gn", _options(adapt_noise=1, bias_random_walk_rad_s2=1e-4))


def test_step_change_weights_follow_jumps_of_the_specific_force_only():
    T = 500
    t = np.arange(T) / RATE_HZ
    q = synth.true_trajectory(t, synth.SynthConfig(duration_s=t[-1], static_s=0.0), np.random.default_rng(2))
    omega = synth.body_rates(t, q)
    acc = quat.rotate(quat.conjugate(q), np.array([0.0, 0.0, 1.0]))  # gravity only: u_t constant in the world
    options = SolverOptions(velocity_prior_m_s=0.1, inertial_acc_noise_g=0.03)
    term = inertial.build_term(t, acc, options, None)
    assert inertial.step_change_weights(term, omega, 0.0) is term.w_vel
    # A rotating body whose specific force is fixed in the world: no change across any step.
    np.testing.assert_allclose(inertial.step_change_weights(term, omega, 0.5), term.w_vel, rtol=1e-9)
    # A 5 g tap on one sample: the two steps touching it lose weight by σ_f² / (σ_f² + (c |Δu|)²), no other.
    tapped = acc.copy()
    tapped[200] += np.array([0.0, 0.0, 5.0])
    term = inertial.build_term(t, tapped, options, None)
    w = inertial.step_change_weights(term, omega, 0.5)
    ratio = w / term.w_vel
    jump = 5.0 * np.linalg.norm(
        quat.rotate(quat.from_rotvec(omega[199] / RATE_HZ), np.array([0.0, 0.0, 1.0]))
    )
    assert ratio[199] == pytest.approx(0.03**2 / (0.03**2 + (0.5 * jump) ** 2), rel=1e-6)
    assert ratio[200] == pytest.approx(0.03**2 / (0.03**2 + (0.5 * 5.0) ** 2), rel=1e-6)
    others = np.delete(ratio, [199, 200])
    np.testing.assert_allclose(others, 1.0, rtol=1e-9)


def test_step_change_factor_leaves_other_presets_alone():
    t, omega, acc = _recording(300)
    imu = ImuSamples(t, omega, acc)
    options = SolverOptions(velocity_prior_m_s=0.1)
    base = solve(imu, "gn", options)
    same = solve(imu, "gn", replace(options, inertial_step_change_factor=0.0, adapt_noise=0))
    np.testing.assert_array_equal(base.q_world_body, same.q_world_body)
    with pytest.raises(OrientrackError, match="inertial_step_change_factor"):
        solve(imu, "gn", replace(options, inertial_step_change_factor=-1.0))
