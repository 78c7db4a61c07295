"""Tests of the specific-force model (orientrack.trajectory.inertial): its gradient and normal matrix against
central differences, and recovery of a known trajectory whose accelerometer carries linear acceleration."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from orientrack import quat, synth
from orientrack.data import ImuSamples
from orientrack.errors import OrientrackError
from orientrack.trajectory import SolverOptions, inertial, problem, solve
from orientrack.trajectory import gauss_newton as gn

RATE_HZ = 100.0


def _perturb(q: np.ndarray, delta: np.ndarray) -> np.ndarray:
    return quat.multiply(q, quat.from_rotvec(delta))


def _truth(T: int, rate_hz: float = RATE_HZ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth true orientation (q_0 = identity) and exact body rates (finite differences of q)."""
    t = np.arange(T) / rate_hz
    amp = np.array([0.5, 0.4, 1.6])
    freq = np.array([0.13, 0.27, 0.19])
    phi = np.stack([amp[i] * np.sin(2 * np.pi * freq[i] * t) for i in range(3)], -1)
    q = quat.from_rotvec(phi)
    return t, q, synth.body_rates(t, q)


def _specific_force(
    t: np.ndarray, q: np.ndarray, v_world_gs: np.ndarray, trapezoid: bool = False
) -> np.ndarray:
    """Body-frame specific force (g) that makes the discrete velocity residual exactly zero."""
    acc_world = np.zeros_like(v_world_gs)
    d = np.diff(v_world_gs, axis=0) / np.diff(t)[:, None]
    if trapezoid:  # ½ (u_t + u_{t+1}) = d_t
        acc_world[0] = d[0]
        for k in range(d.shape[0]):
            acc_world[k + 1] = 2.0 * d[k] - acc_world[k]
    else:
        acc_world[:-1] = d
        acc_world[-1] = acc_world[-2]
    acc_world[:, 2] += 1.0
    return quat.rotate(quat.conjugate(q), acc_world)


def _hand_motion(t: np.ndarray) -> np.ndarray:
    """World velocity (g·s) of a bounded, jerky hand motion: horizontal accelerations up to ~0.5 g."""
    v = np.zeros((t.shape[0], 3))
    for k, (f, a) in enumerate([(1.3, 0.04), (2.1, 0.03), (0.9, 0.02)]):
        v[:, k] = a * np.sin(2 * np.pi * f * t + k) * np.sin(np.pi * t / t[-1]) ** 2
    return v


def _small_case(T: int, seed: int, bias: str, position: bool, timing: str, **extra):
    """A T-sample hand motion with noisy specific force: (t, omega, acc, options, the rng that made the noise)."""
    t, q_true, omega = _truth(T)
    rng = np.random.default_rng(seed)
    acc = _specific_force(t, q_true, _hand_motion(t)) + rng.normal(0, 0.05, (T, 3))
    options = SolverOptions(
        estimate_bias=bias != "none",
        bias_random_walk_rad_s2=0.01 if bias == "random_walk" else None,
        velocity_prior_m_s=0.5,
        position_prior_m=0.3 if position else None,
        inertial_acc_timing=timing,
        **extra,
    )
    return t, omega, acc, options, rng


def _state(p, term, q, b, v):
    ev = gn.evaluate(p, q.T.copy(), None if b is None else (b if b.ndim == 1 else b.T.copy()))
    r, R = inertial.residuals(q.T.copy(), v.T.copy(), term)
    return ev, r, R, ev.cost + inertial.cost(r, v.T.copy(), term)


@pytest.mark.parametrize(
    "bias, position, timing",
    [
        ("none", False, "forward"),
        ("constant", False, "forward"),
        ("random_walk", False, "forward"),
        ("constant", True, "forward"),
        ("random_walk", True, "trapezoid"),
        ("constant", False, "trapezoid"),
    ],
)
def test_gradient_matches_central_differences(bias: str, position: bool, timing: str) -> None:
    T = 7
    t, omega, acc, options, rng = _small_case(T, 3, bias, position, timing, inertial_acc_noise_g=0.1)
    p, q, _, _ = problem.build_problem(t, omega + 0.03, acc, options, None)
    term = inertial.build_term(t, acc, options)
    q = _perturb(q, rng.normal(0, 0.05, (T, 3)))
    v = rng.normal(0, 0.01, (T, 6 if position else 3))
    b = {"none": None, "constant": np.array([0.01, 0.02, -0.03]), "random_walk": rng.normal(0, 0.02, (T, 3))}
    b = b[bias]
    ev, r, R, _ = _state(p, term, q, b, v)
    bc = None if b is None else (b if b.ndim == 1 else b.T.copy())
    A, U, grad, C, Dg = gn.linearize(p, ev, bc)
    A2, U2, g2 = inertial.add_normal_terms(A, U, grad, r, R, v.T.copy(), term)
    n = v.shape[1]
    m = g2.shape[0] - n
    assert A2.shape == (m + n, m + n, T) and U2.shape == (m + n, m + n, T - 1)
    analytic = g2.T  # (T, m + n): δ_t, (b_t,) v_t (, p_t)

    def f(d: np.ndarray) -> float:
        qq = _perturb(q, d[:, :3])
        bb = b
        if bias == "random_walk":
            bb = b + d[:, 3:6]
        return _state(p, term, qq, bb, v + d[:, m:])[3]

    h = 1e-6
    fd = np.zeros((T, m + n))
    for i in range(T):
        for j in range(m + n):
            d = np.zeros((T, m + n))
            d[i, j] = h
            fd[i, j] = (f(d) - f(-d)) / (2 * h)
    assert np.allclose(analytic, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
    assert np.abs(fd[:, m:]).max() > 0.1 and np.abs(fd[:, :3]).max() > 0.1
    if position:
        assert np.abs(fd[:, m + 3 :]).max() > 0.1


@pytest.mark.parametrize("position, timing", [(False, "forward"), (True, "forward"), (True, "trapezoid")])
def test_normal_matrix_is_the_hessian_of_the_velocity_term_at_zero_residual(
    position: bool, timing: str
) -> None:
    """Exact data (velocity and position residuals zero at the true q, v, p): JᵀWJ of the term equals its
    Hessian."""
    T = 6
    t, q_true, _ = _truth(T)
    v_true = _hand_motion(np.arange(T) / RATE_HZ * 50.0)
    acc = _specific_force(t, q_true, v_true, trapezoid=timing == "trapezoid")
    options = SolverOptions(
        velocity_prior_m_s=0.3,
        inertial_acc_noise_g=0.05,
        position_prior_m=0.2 if position else None,
        inertial_acc_timing=timing,
    )
    term = inertial.build_term(t, acc, options)
    if position:
        p_true = np.concatenate([np.zeros((1, 3)), np.cumsum(v_true[:-1] * np.diff(t)[:, None], axis=0)])
        v_true = np.hstack([v_true, p_true])
    term.g_mag = 1.0
    qc, vc = q_true.T.copy(), v_true.T.copy()
    r, _ = inertial.residuals(qc, vc, term)
    assert np.abs(r).max() < 1e-12
    if position:
        assert np.abs(inertial.position_residuals(vc, term)).max() < 1e-12
    M = 3 + v_true.shape[1]

    def gradient(d: np.ndarray) -> np.ndarray:
        qq = _perturb(q_true, d[:, :3]).T.copy()
        vv = (v_true + d[:, 3:]).T.copy()
        r, R = inertial.residuals(qq, vv, term)
        zero = np.zeros((3, 3, T)), np.zeros((3, 3, T - 1)), np.zeros((3, T))
        return inertial.add_normal_terms(*zero, r, R, vv, term)[2].T.ravel()

    r, R = inertial.residuals(qc, vc, term)
    A, U, _ = inertial.add_normal_terms(
        np.zeros((3, 3, T)), np.zeros((3, 3, T - 1)), np.zeros((3, T)), r, R, vc, term
    )
    H = np.zeros((T * M, T * M))
    for k in range(T):
        H[k * M : (k + 1) * M, k * M : (k + 1) * M] = A[:, :, k]
    for k in range(T - 1):
        H[k * M : (k + 1) * M, (k + 1) * M : (k + 2) * M] = U[:, :, k]
        H[(k + 1) * M : (k + 2) * M, k * M : (k + 1) * M] = U[:, :, k].T
    n = T * M
    h = 1e-7
    fd = np.zeros((n, n))
    for i in range(n):
        d = np.zeros(n)
        d[i] = h
        fd[:, i] = (gradient(d.reshape(T, M)) - gradient(-d.reshape(T, M))) / (2 * h)
    assert np.allclose(H, fd, rtol=1e-4, atol=1e-6 * np.abs(H).max())
    assert np.abs(H[:3, 3:6]).max() > 0  # orientation and velocity are coupled


def _tilt_deg(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    ez = np.array([0.0, 0.0, 1.0])
    ga, gb = quat.rotate(quat.conjugate(q_a), ez), quat.rotate(quat.conjugate(q_b), ez)
    return np.degrees(np.arccos(np.clip(np.sum(ga * gb, axis=-1), -1.0, 1.0)))


def test_specific_force_model_recovers_tilt_under_linear_acceleration() -> None:
    """A hand-held motion with up to ~0.5 g of horizontal acceleration and a gyro whose scale is 4 % off:
    the per-sample gravity model tilts toward the linear acceleration, the velocity state does not."""
    T = 3000
    t, q_true, omega = _truth(T)
    rng = np.random.default_rng(0)
    acc = _specific_force(t, q_true, _hand_motion(t)) + rng.normal(0, 0.01, (T, 3))
    gyro = omega * np.array([1.04, 0.97, 1.03]) + rng.normal(0, 0.005, (T, 3))
    imu = ImuSamples(t_s=t, omega_body_rad_s=gyro, acc_body_g=acc, source="synthetic")
    base = SolverOptions(gyro_scale_sigma=0.05, estimate_bias=False)
    plain = solve(imu, "gn", base)
    model = solve(
        imu, "gn", SolverOptions(**{**base.__dict__, "velocity_prior_m_s": 0.3, "position_prior_m": 0.3})
    )
    tilt_plain = float(np.sqrt(np.mean(_tilt_deg(plain.q_world_body, q_true) ** 2)))
    tilt_model = float(np.sqrt(np.mean(_tilt_deg(model.q_world_body, q_true) ** 2)))
    assert model.velocity_m_s is not None and model.velocity_m_s.shape == (T, 3)
    assert plain.velocity_m_s is None
    v_true = _hand_motion(t) * inertial.G_M_S2
    v_err = np.sqrt(np.mean((model.velocity_m_s - v_true) ** 2))
    assert tilt_model < 0.5 * tilt_plain, (tilt_model, tilt_plain)
    assert tilt_model < 1.0, tilt_model
    assert v_err < 0.8 * np.sqrt(np.mean(v_true**2)), v_err  # the velocity follows the true one
    assert model.converged and model.cost_history[-1] <= model.cost_history[0]


def test_backward_acc_timing_pairs_each_step_with_the_sample_that_ends_it() -> None:
    t, q, _ = _truth(10)
    acc = _specific_force(t, q, _hand_motion(t))
    fwd = inertial.build_term(t, acc, SolverOptions(velocity_prior_m_s=1.0))
    bwd = inertial.build_term(t, acc, SolverOptions(velocity_prior_m_s=1.0, inertial_acc_timing="backward"))
    assert np.array_equal(fwd.acc, acc.T) and np.array_equal(bwd.acc[:, :-1], acc[1:].T)
    r_fwd, _ = inertial.residuals(q.T.copy(), np.zeros((3, 10)), fwd)
    r_bwd, _ = inertial.residuals(q.T.copy(), np.zeros((3, 10)), bwd)
    assert not np.allclose(r_fwd, r_bwd)


def test_rejects_bad_velocity_options() -> None:
    t, q, omega = _truth(10)
    imu = ImuSamples(t_s=t, omega_body_rad_s=omega, acc_body_g=_specific_force(t, q, np.zeros((10, 3))))
    with pytest.raises(OrientrackError, match="velocity_prior_m_s"):
        solve(imu, "gn", SolverOptions(velocity_prior_m_s=0.0))
    with pytest.raises(OrientrackError, match="inertial_gravity_scale"):
        solve(imu, "gn", SolverOptions(velocity_prior_m_s=1.0, inertial_gravity_scale=-1.0))
    with pytest.raises(OrientrackError, match="inertial_acc_timing"):
        solve(imu, "gn", SolverOptions(velocity_prior_m_s=1.0, inertial_acc_timing="middle"))
    with pytest.raises(OrientrackError, match="velocity_prior_m_s"):
        inertial.build_term(t, imu.acc_body_g, SolverOptions())


def _dense_system(ctx, x):
    """Dense H and g of inertial.linearize over [δ_t, (b_t,) (v_t, p_t)] for every t, then the border."""
    ev, r, R, _ = inertial.evaluate(ctx, x)
    A, U, grad, border, Dg = inertial.linearize(ctx, x, ev, r, R)
    M, T = grad.shape
    k = 0 if border is None else border.shape[1]
    n = T * M + k
    H = np.zeros((n, n))
    for t in range(T):
        H[t * M : (t + 1) * M, t * M : (t + 1) * M] = A[:, :, t]
    for t in range(T - 1):
        H[t * M : (t + 1) * M, (t + 1) * M : (t + 2) * M] = U[:, :, t]
        H[(t + 1) * M : (t + 2) * M, t * M : (t + 1) * M] = U[:, :, t].T
    g = grad.T.ravel()
    if k:
        Cb = border.transpose(2, 0, 1).reshape(T * M, k)
        H[: T * M, T * M :] = Cb
        H[T * M :, : T * M] = Cb.T
        H[T * M :, T * M :] = Dg[:k]
        g = np.concatenate([g, Dg[k]])
    return H, g, M, k


def _shift(x, d, M, k):
    """The state after the perturbation vector d (layout of _dense_system)."""
    T = x.q.shape[1]
    dx = d[: T * M].reshape(T, M).T
    return inertial._retract(x, dx, d[T * M :] if k else None)


@pytest.mark.parametrize("velocity", [False, True])
def test_gyro_scale_state_gradient_and_hessian_match_central_differences(velocity: bool) -> None:
    """With a scale state (and the constant bias and velocity state), the assembled gradient is the exact
    gradient of the cost and, on exact data at the truth, the normal matrix is the Hessian."""
    T = 6
    t, q_true, omega = _truth(T)
    scale = np.array([1.05, 0.96, 1.02])
    bias = np.array([0.02, -0.01, 0.03])
    v_true = _hand_motion(np.arange(T) / RATE_HZ * 50.0)
    acc = _specific_force(t, q_true, v_true if velocity else np.zeros((T, 3)))
    options = SolverOptions(
        robust_loss=None,
        acc_magnitude_sigma=None,
        bias_prior_rad_s=1e6,
        gyro_scale_prior=1e6,
        velocity_prior_m_s=1e6 if velocity else None,
    )
    omega_meas = omega + bias
    p, _, _, _ = problem.build_problem(t, omega_meas, acc, options, None)
    p.q_ref = q_true[0]
    p.w_rest = np.array([2.0, 0, 0, 1.0, 0, 0])  # rest pseudo-measurements: nonzero residual, kept small
    term = inertial.build_term(t, acc, options) if velocity else None
    if velocity:
        p.w_acc = 0.0 * p.w_acc  # the unit-gravity residual is not zero under linear acceleration
    # the scale multiplies a reference rate (the 1 s average in the solver); any rate tests the algebra
    ref = p.omega_c * np.array([[0.9], [1.1], [1.0]])
    ctx = inertial._Context(
        p, term, p.omega_c - (scale - 1.0)[:, None] * ref, ref, 1.0 / options.gyro_scale_prior**2
    )
    x0 = inertial._State(q_true.T.copy(), bias.copy(), scale - 1.0, v_true.T.copy() if velocity else None)
    # Gradient: at a perturbed point, against central differences of the cost.
    rng = np.random.default_rng(1)
    H, g, M, k = _dense_system(ctx, x0)
    x1 = _shift(x0, rng.normal(0, 0.03, g.shape[0]), M, k)
    _, g1, _, _ = _dense_system(ctx, x1)

    def cost(d):
        return inertial.evaluate(ctx, _shift(x1, d, M, k))[3]

    h = 1e-6
    fd = np.array([(cost(h * e) - cost(-h * e)) / (2 * h) for e in np.eye(g.shape[0])])
    assert np.allclose(g1, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
    assert np.abs(fd[-3:]).max() > 1e-3  # the scale gradient is exercised
    # Hessian at the truth (gyro, gravity and velocity residuals zero; the rest terms are linear in b, s).
    p.w_rest = None
    H, g, M, k = _dense_system(ctx, x0)
    assert np.abs(g).max() < 1e-6

    def gradient(d):
        return _dense_system(ctx, _shift(x0, d, M, k))[1]

    h = 1e-7
    fdH = np.stack([(gradient(h * e) - gradient(-h * e)) / (2 * h) for e in np.eye(g.shape[0])], axis=1)
    assert np.allclose(H, fdH, rtol=1e-4, atol=1e-5 * np.abs(H).max())
    assert np.abs(H[: T * M, -3:]).max() > 0  # orientation and scale are coupled


def test_gyro_scale_state_recovers_a_miscalibrated_gyro() -> None:
    T = 3000
    t, q_true, omega = _truth(T)
    rng = np.random.default_rng(2)
    acc = _specific_force(t, q_true, np.zeros((T, 3))) + rng.normal(0, 0.01, (T, 3))
    scale = np.array([1.06, 0.95, 1.03])
    imu = ImuSamples(t_s=t, omega_body_rad_s=omega / scale + rng.normal(0, 0.005, (T, 3)), acc_body_g=acc)
    res = solve(imu, "gn", SolverOptions(gyro_scale_prior=0.1))
    plain = solve(imu, "gn", SolverOptions())
    assert res.gyro_scale is not None and plain.gyro_scale is None
    assert np.allclose(res.gyro_scale, scale, atol=0.01), res.gyro_scale
    err = np.sqrt(np.mean(np.degrees(quat.angle_between(res.q_world_body, q_true)) ** 2))
    err_plain = np.sqrt(np.mean(np.degrees(quat.angle_between(plain.q_world_body, q_true)) ** 2))
    assert err < 0.3 * err_plain, (err, err_plain)


def _dense(A: np.ndarray, U: np.ndarray) -> np.ndarray:
    m, _, T = A.shape
    H = np.zeros((m * T, m * T))
    for t in range(T):
        H[m * t : m * t + m, m * t : m * t + m] = A[:, :, t]
        if t < T - 1:
            H[m * t : m * t + m, m * t + m : m * t + 2 * m] = U[:, :, t]
            H[m * t + m : m * t + 2 * m, m * t : m * t + m] = U[:, :, t].T
    return H


@pytest.mark.parametrize("with_border", [False, True])
def test_step_in_the_narrow_band_order_equals_the_dense_solve(with_border: bool) -> None:
    """[v_t, δ_t] order stores a band of 8 instead of 11; the step must equal a dense solve in the [δ, v] order."""
    rng = np.random.default_rng(5)
    m, T, lam = 6, 7, 1e-3
    U = rng.normal(size=(m, m, T - 1))
    U[3:, :3] = 0.0  # H[t, t+1][v_t, δ_{t+1}] = 0: v_t couples to δ_t and v_{t+1} only
    A = np.zeros((m, m, T))
    for t in range(T):
        B = rng.normal(size=(m, m))
        A[:, :, t] = B @ B.T + 3 * m * np.eye(m)
    grad = rng.normal(size=(m, T))
    order, kd = inertial._state_order(U)
    assert kd == 8 and list(order) == [3, 4, 5, 0, 1, 2]
    H = _dense(A, U)
    H[np.diag_indices_from(H)] *= 1.0 + lam
    border = Dg = None
    if with_border:
        k = 3
        border = rng.normal(size=(m, k, T))
        Dg = np.zeros((k + 1, k))
        Dg[:k] = np.diag([50.0, 60.0, 70.0])
        Dg[k] = rng.normal(size=k)
    dx, dy = inertial._solve_step(A, U, grad, border, Dg, lam)
    if border is None:
        expected = np.linalg.solve(H, -grad.T.ravel())
        np.testing.assert_allclose(dx, expected.reshape(T, m).T, rtol=1e-10, atol=1e-12)
        assert dy is None
    else:
        assert Dg is not None
        C = border.transpose(2, 0, 1).reshape(T * m, -1)
        D = Dg[:3] + lam * np.diag(np.diag(Dg[:3]))
        full = np.block([[H, C], [C.T, D]])
        sol = np.linalg.solve(full, np.concatenate([-grad.T.ravel(), -Dg[3]]))
        np.testing.assert_allclose(dx, sol[: T * m].reshape(T, m).T, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(dy, sol[T * m :], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("with_border", [False, True])
def test_predicted_decrease_is_the_dense_model_decrease_of_the_step(with_border: bool) -> None:
    """The inertial LM stops on gauss_newton._predicted_decrease, ½ (-gᵀδ + λ δᵀ diag(H) δ): it must equal
    -gᵀδ - ½ δᵀHδ of the undamped dense model."""
    rng = np.random.default_rng(8)
    m, T, lam = 6, 5, 0.3
    U = rng.normal(size=(m, m, T - 1))
    U[3:, :3] = 0.0
    A = np.zeros((m, m, T))
    for t in range(T):
        B = rng.normal(size=(m, m))
        A[:, :, t] = B @ B.T + 3 * m * np.eye(m)
    grad = rng.normal(size=(m, T))
    H = _dense(A, U)
    g = grad.T.ravel()
    border = Dg = None
    if with_border:
        k = 3
        border = rng.normal(size=(m, k, T))
        Dg = np.zeros((k + 1, k))
        Dg[:k] = np.diag([50.0, 60.0, 70.0]) + 0.1
        Dg[k] = rng.normal(size=k)
        C = border.transpose(2, 0, 1).reshape(T * m, -1)
        H = np.block([[H, C], [C.T, Dg[:k]]])
        g = np.concatenate([g, Dg[k]])
    dx, dy = inertial._solve_step(A, U, grad, border, Dg, lam)
    d = dx.T.ravel() if dy is None else np.concatenate([dx.T.ravel(), dy])
    expected = -g @ d - 0.5 * d @ H @ d
    got = gn._predicted_decrease(A, grad, Dg if border is not None else None, dx, dy, lam)
    assert expected > 0
    np.testing.assert_allclose(got, expected, rtol=1e-10)


def test_dropout_gravity_weights_cap_sigma_on_gap_samples_only() -> None:
    w = np.array([4.0, 1.0, 0.0, 1.0, 1.0, 400.0, 1.0])
    gap = np.array([False, False, True, True, False, True, False])
    out = inertial.dropout_gravity_weights(w, gap, 0.1)
    # gap samples and the sample before each: at least 1/0.1² = 100; invalid readings (w = 0) stay 0
    np.testing.assert_allclose(out, [4.0, 100.0, 0.0, 100.0, 100.0, 400.0, 1.0], rtol=1e-12)
    np.testing.assert_array_equal(w, [4.0, 1.0, 0.0, 1.0, 1.0, 400.0, 1.0])  # input untouched


def test_dropout_accelerometer_cap_carries_tilt_through_a_lift_in_a_gyro_dropout() -> None:
    """A 2 s gyro lock-up while the body is lifted (vertical specific force 0.7-1.3 g) and keeps turning: the
    magnitude gating ignores the accelerometer there; with the cap it carries the tilt, and nothing changes
    without a dropout mask."""
    T = 1200
    t, q_true, omega = _truth(T)
    v = np.zeros((T, 3))
    lift = (t > 4.0) & (t < 6.0)
    v[lift, 2] = 0.2 * np.sin(np.pi * (t[lift] - 4.0) / 2.0) ** 2  # g·s: up and down, peak ~0.3 g
    rng = np.random.default_rng(3)
    acc = _specific_force(t, q_true, v) + rng.normal(0, 0.005, (T, 3))
    norm = np.linalg.norm(acc, axis=1)
    assert norm[lift].max() > 1.25 and norm[lift].min() < 0.8
    gyro = omega + rng.normal(0, 0.003, (T, 3))
    mask = (t > 3.9) & (t < 6.1)
    gyro[mask] = 0.0  # locked output
    imu = ImuSamples(t_s=t, omega_body_rad_s=gyro, acc_body_g=acc, source="synthetic")
    base = SolverOptions(velocity_prior_m_s=0.1, estimate_bias=False)
    capped = SolverOptions(velocity_prior_m_s=0.1, estimate_bias=False, dropout_acc_noise_g=0.1)
    plain = solve(imu, "gn", base, dropout_mask=mask)
    fixed = solve(imu, "gn", capped, dropout_mask=mask)
    err_plain = float(np.sqrt(np.mean(_tilt_deg(plain.q_world_body, q_true)[mask] ** 2)))
    err_fixed = float(np.sqrt(np.mean(_tilt_deg(fixed.q_world_body, q_true)[mask] ** 2)))
    assert err_fixed < 0.5 * err_plain, (err_fixed, err_plain)
    no_mask = [solve(imu, "gn", o).q_world_body for o in (base, capped)]
    np.testing.assert_array_equal(no_mask[0], no_mask[1])
    with pytest.raises(OrientrackError, match="dropout_acc_noise_g"):
        solve(imu, "gn", SolverOptions(velocity_prior_m_s=0.1, dropout_acc_noise_g=0.0))


@pytest.mark.parametrize(
    "bias, position, timing, scale",
    [
        ("none", False, "forward", False),
        ("constant", True, "trapezoid", False),
        ("random_walk", False, "backward", False),
        ("constant", False, "backward", True),
        ("none", False, "forward", True),
    ],
)
def test_gradient_alone_equals_the_linearisation_gradient(
    bias: str, position: bool, timing: str, scale: bool
) -> None:
    """inertial.gradient (the report after convergence, no normal-matrix blocks) is linearize's gradient."""
    T = 9
    t, omega, acc, options, rng = _small_case(
        T, 7, bias, position, timing, gyro_scale_prior=0.05 if scale else None
    )
    p, q, _, _ = problem.build_problem(t, omega + 0.03, acc, options, None)
    term = inertial.build_term(t, acc, options)
    ref = p.omega_c * np.array([[0.9], [1.1], [1.0]])
    ctx = inertial._Context(p, term, p.omega_c.copy(), ref, 1.0 / 0.05**2 if scale else None)
    b = {"none": None, "constant": np.array([0.01, 0.02, -0.03]), "random_walk": rng.normal(0, 0.02, (3, T))}
    x = inertial._State(
        _perturb(q, rng.normal(0, 0.05, (T, 3))).T.copy(),
        b[bias],
        np.array([0.01, -0.02, 0.03]) if scale else None,
        rng.normal(0, 0.01, (6 if position else 3, T)),
    )
    ev, r, R, _ = inertial.evaluate(ctx, x)
    _, _, grad, border, Dg = inertial.linearize(ctx, x, ev, r, R)
    g_alone, g_border = inertial.gradient(ctx, x, ev, r, R)
    np.testing.assert_allclose(g_alone, grad, rtol=1e-12, atol=1e-12 * np.abs(grad).max())
    if border is None:
        assert g_border is None
    else:
        assert g_border is not None and Dg is not None
        np.testing.assert_allclose(g_border, Dg[border.shape[1]], rtol=1e-12)
    assert np.abs(grad[-3:]).max() > 0.0  # the velocity rows are exercised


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
    with pytest.raises(OrientrackError, match="inertial_step_change_factor"):
        solve(ImuSamples(t, omega, acc), "gn", replace(options, inertial_step_change_factor=-1.0))
