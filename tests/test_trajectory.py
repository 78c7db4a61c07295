"""Tests of orientrack.trajectory: integration, the original cost and its gradient, residual Jacobians,
the banded normal equations, and the solvers on synthetic data with a known answer."""

from __future__ import annotations

import numpy as np
import pytest

from orientrack import quat, synth
from orientrack.data import ImuSamples
from orientrack.errors import OrientrackError
from orientrack.trajectory import (
    SolverOptions,
    banded,
    detect_rest,
    integrate_gyro,
    original_cost,
    problem,
    solve,
)
from orientrack.trajectory import gauss_newton as gn
from orientrack.trajectory.cost import (
    gravity_jacobian,
    gravity_residuals,
    gyro_jacobians,
    gyro_residuals,
    tangent_gradient,
)
from orientrack.trajectory.integrate import _loop_product, cumulative_product

RATE_HZ = 100.0


def _truth(T: int = 1500, rate_hz: float = RATE_HZ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth true trajectory (sum of sinusoids in the rotation vector, q_0 = identity) and exact body rates.

    The rates come from finite differences of the true quaternions, so integrating them reproduces q exactly.
    """
    t = np.arange(T) / rate_hz
    amp = np.array([0.9, 0.7, 1.6])
    freq = np.array([0.13, 0.27, 0.19])
    phi = np.stack([amp[i] * np.sin(2 * np.pi * freq[i] * t) for i in range(3)], -1)
    phi[:, 0] += 0.3 * np.sin(2 * np.pi * 0.41 * t) ** 2
    q = quat.from_rotvec(phi)
    return t, q, synth.body_rates(t, q)


def _imu(
    T: int = 1500,
    bias: tuple[float, float, float] = (0.0, 0.0, 0.0),
    gyro_noise: float = 0.005,
    acc_noise: float = 0.01,
    seed: int = 0,
) -> tuple[ImuSamples, np.ndarray]:
    rng = np.random.default_rng(seed)
    t, q, omega = _truth(T)
    acc = quat.rotate(quat.conjugate(q), np.array([0.0, 0.0, 1.0])) + rng.normal(0, acc_noise, (T, 3))
    omega_meas = omega + np.asarray(bias) + rng.normal(0, gyro_noise, (T, 3))
    return ImuSamples(t_s=t, omega_body_rad_s=omega_meas, acc_body_g=acc, source="synthetic"), q


def _err_deg(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    return np.degrees(quat.angle_between(q_a, q_b))


# ---------------------------------------------------------------- integration


def test_integrate_gyro_reproduces_true_trajectory_from_exact_rates() -> None:
    t, q, omega = _truth(3000)
    q_int = integrate_gyro(t, omega)
    assert _err_deg(q_int, q).max() < 1e-9
    assert np.allclose(np.linalg.norm(q_int, axis=-1), 1.0)


def test_integrate_gyro_starts_from_q0() -> None:
    t, q, omega = _truth(200)
    q0 = quat.from_rotvec([0.2, -0.1, 0.5])
    q_int = integrate_gyro(t, omega, q0=q0)
    assert _err_deg(q_int, quat.multiply(q0, q)).max() < 1e-9


@pytest.mark.parametrize("n", [1, 5, 256, 257, 1000, 4099])
def test_blocked_cumulative_product_matches_loop(n: int) -> None:
    rng = np.random.default_rng(n)
    q = quat.normalize(rng.normal(size=(n, 4)))
    assert np.allclose(cumulative_product(q), _loop_product(q), atol=1e-12)


def test_integrate_gyro_holds_orientation_over_dropout() -> None:
    t, _, omega = _truth(400)
    mask = np.zeros(400, bool)
    mask[100:150] = True
    q_int = integrate_gyro(t, omega, dropout_mask=mask)
    # Samples 100..149 are invalid, so q_100 = ... = q_150 ("no rotation").
    assert _err_deg(q_int[100:151], q_int[100]).max() < 1e-12
    assert _err_deg(q_int[99], q_int[100]).max() > 1e-3


def test_integrate_gyro_rejects_bad_input() -> None:
    with pytest.raises(OrientrackError, match="expected t_s of shape"):
        integrate_gyro(np.arange(5.0), np.zeros((4, 3)))
    with pytest.raises(OrientrackError, match="strictly increasing"):
        integrate_gyro(np.array([0.0, 1.0, 1.0]), np.zeros((3, 3)))
    with pytest.raises(OrientrackError, match="dropout_mask"):
        integrate_gyro(np.arange(3.0), np.zeros((3, 3)), dropout_mask=np.zeros(2, bool))


# ---------------------------------------------------------------- original cost


def _random_problem(T: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.005, 0.02, T))
    omega = rng.normal(0, 2.0, (T, 3))
    acc = rng.normal(0, 0.3, (T, 3)) + [0, 0, 1]
    return t, omega, acc


def _fd_gradient(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    g = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        xp, xm = x.copy(), x.copy()
        xp[idx] += h
        xm[idx] -= h
        g[idx] = (f(xp) - f(xm)) / (2 * h)
    return g


@pytest.mark.parametrize("unit", [True, False])
def test_original_cost_gradient_matches_central_differences(unit: bool) -> None:
    T = 8
    t, omega, acc = _random_problem(T, 1)
    rng = np.random.default_rng(2)
    q = integrate_gyro(t, omega)
    q = quat.normalize(quat.multiply(q, quat.from_rotvec(rng.normal(0, 0.3, (T, 3)))))
    if not unit:
        q = q * rng.uniform(0.6, 1.4, (T, 1))
    cost, grad = original_cost(q, t, omega, acc, return_gradient=True)
    fd = _fd_gradient(lambda x: original_cost(x, t, omega, acc), q)
    assert np.abs(grad - fd).max() < 1e-6 * max(1.0, np.abs(fd).max())
    assert np.abs(grad).max() > 0.1  # the comparison is not trivial


def test_original_cost_formula_values() -> None:
    t, omega, acc = _random_problem(6, 3)
    q = integrate_gyro(t, omega)
    # Along the gyro integration only the gravity term remains: ½ Σ_{t>=1} |a_t - R_tᵀ e_z|².
    r, _ = gravity_residuals(q[1:], acc[1:])
    assert original_cost(q, t, omega, acc) == pytest.approx(0.5 * np.sum(r * r), rel=1e-12)
    # Rotating one sample by a small angle about an axis adds ½ α² per adjacent gyro residual (two of them).
    q2 = q.copy()
    q2[3] = quat.multiply(q[3], quat.from_rotvec([0.0, 0.01, 0.0]))
    r2, _ = gravity_residuals(q2[1:], acc[1:])
    expected = 0.5 * np.sum(r2 * r2) + 2 * 0.5 * 0.01**2
    assert original_cost(q2, t, omega, acc) == pytest.approx(expected, rel=1e-9)
    # q and -q are one rotation.
    q3 = q2.copy()
    q3[2] *= -1
    assert original_cost(q3, t, omega, acc) == pytest.approx(original_cost(q2, t, omega, acc), rel=1e-12)


def test_original_cost_rejects_bad_shapes() -> None:
    with pytest.raises(OrientrackError, match="expected q_world_body"):
        original_cost(np.zeros((3, 4)), np.arange(3.0), np.zeros((3, 3)), np.zeros((2, 3)))


def test_tangent_gradient_matches_directional_derivative() -> None:
    t, omega, acc = _random_problem(6, 4)
    rng = np.random.default_rng(5)
    q = quat.normalize(quat.multiply(integrate_gyro(t, omega), quat.from_rotvec(rng.normal(0, 0.2, (6, 3)))))
    _, grad = original_cost(q, t, omega, acc, return_gradient=True)
    g_tan = tangent_gradient(q, grad)

    def f(d: np.ndarray) -> float:
        return original_cost(quat.multiply(q, quat.from_rotvec(d)), t, omega, acc)

    assert np.allclose(g_tan, _fd_gradient(f, np.zeros((6, 3))), atol=1e-7)


# ---------------------------------------------------------------- manifold residuals and Jacobians


def _perturb(q: np.ndarray, delta: np.ndarray) -> np.ndarray:
    return quat.multiply(q, quat.from_rotvec(delta))


@pytest.mark.parametrize("scale", [1e-3, 0.5])
def test_gyro_jacobians_match_central_differences(scale: float) -> None:
    rng = np.random.default_rng(6)
    N = 5
    qa = quat.normalize(rng.normal(size=(N, 4)))
    phi = rng.normal(0, 0.3, (N, 3))
    # q_{t+1} near q_t Exp(φ) so that e is of size ~scale.
    qb = quat.multiply(
        quat.multiply(qa, quat.from_rotvec(phi)), quat.from_rotvec(rng.normal(0, scale, (N, 3)))
    )

    def res(qa_: np.ndarray, qb_: np.ndarray, phi_: np.ndarray) -> np.ndarray:
        e, _ = gyro_residuals(np.stack([qa_, qb_]), phi_[None])
        return e[0]

    for n in range(N):
        e, step = gyro_residuals(np.stack([qa[n], qb[n]]), phi[n][None])
        J_a, J_b, J_phi = gyro_jacobians(e, step, phi[n][None])
        h = 1e-6
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            fd_a = (res(_perturb(qa[n], d), qb[n], phi[n]) - res(_perturb(qa[n], -d), qb[n], phi[n])) / (
                2 * h
            )
            fd_b = (res(qa[n], _perturb(qb[n], d), phi[n]) - res(qa[n], _perturb(qb[n], -d), phi[n])) / (
                2 * h
            )
            fd_p = (res(qa[n], qb[n], phi[n] + d) - res(qa[n], qb[n], phi[n] - d)) / (2 * h)
            assert np.allclose(J_a[0][:, k], fd_a, atol=1e-7)
            assert np.allclose(J_b[0][:, k], fd_b, atol=1e-7)
            assert np.allclose(J_phi[0][:, k], fd_p, atol=1e-7)


def test_gravity_jacobian_matches_central_differences() -> None:
    rng = np.random.default_rng(7)
    q = quat.normalize(rng.normal(size=(4, 4)))
    a = rng.normal(size=(4, 3))
    _, g_body = gravity_residuals(q, a)
    J = gravity_jacobian(g_body)
    h = 1e-6
    for k in range(3):
        d = np.zeros((4, 3))
        d[:, k] = h
        fd = (gravity_residuals(_perturb(q, d), a)[0] - gravity_residuals(_perturb(q, -d), a)[0]) / (2 * h)
        assert np.allclose(J[:, :, k], fd, atol=1e-8)


# ---------------------------------------------------------------- normal equations


def _dense(A: np.ndarray, U: np.ndarray) -> np.ndarray:
    T, m, _ = A.shape
    H = np.zeros((T * m, T * m))
    for t in range(T):
        H[t * m : (t + 1) * m, t * m : (t + 1) * m] = A[t]
        if t < T - 1:
            H[t * m : (t + 1) * m, (t + 1) * m : (t + 2) * m] = U[t]
            H[(t + 1) * m : (t + 2) * m, t * m : (t + 1) * m] = U[t].T
    return H


@pytest.mark.parametrize("m", [3, 6])
def test_banded_solve_matches_dense(m: int) -> None:
    rng = np.random.default_rng(m)
    T = 9
    X = rng.normal(size=(T, m, m))
    A = X @ np.swapaxes(X, 1, 2) + 4 * m * np.eye(m)
    U = rng.normal(size=(T - 1, m, m))
    H = _dense(A, U)
    rhs = rng.normal(size=T * m)
    Ac, Uc = A.transpose(1, 2, 0), U.transpose(1, 2, 0)  # component-major (m, m, T)
    assert np.allclose(banded.solve_band(banded.to_band(Ac, Uc), rhs), np.linalg.solve(H, rhs))
    C = rng.normal(size=(T * m, 3))
    D = C.T @ np.linalg.solve(H, C) + 5 * np.eye(3)
    rb = rng.normal(size=3)
    x, y = banded.solve_bordered(banded.to_band(Ac, Uc), np.asfortranarray(np.column_stack([rhs, C])), D, rb)
    full = np.block([[H, C], [C.T, D]])
    assert np.allclose(np.concatenate([x, y]), np.linalg.solve(full, np.concatenate([rhs, rb])))


def test_to_band_order_stores_the_permuted_blocks() -> None:
    """to_band(order=o) writes exactly the band of the blocks permuted with np.ix_(o, o) (no copies needed)."""
    rng = np.random.default_rng(11)
    m, T = 6, 10
    X = rng.normal(size=(m, m, T))
    A = X + X.transpose(1, 0, 2)
    U = rng.normal(size=(m, m, T - 1))
    U[3:, :3] = 0.0  # so that the order [3, 4, 5, 0, 1, 2] has the narrower band 8
    order = np.array([3, 4, 5, 0, 1, 2])
    ix = np.ix_(order, order)
    expected = banded.to_band(A[ix], U[ix], diag_scale=1.5, bandwidth=8)
    got = banded.to_band(A, U, diag_scale=1.5, bandwidth=8, order=order)
    assert np.array_equal(got, expected)
    assert not np.array_equal(got[0], banded.to_band(A, U, diag_scale=1.5)[0])  # the order is applied


def _evaluate(p, q: np.ndarray, b: np.ndarray | None):
    """gn.evaluate on (T, 4) quaternions and (3,) / (T, 3) biases (it works component-major)."""
    return gn.evaluate(p, q.T.copy(), None if b is None else (b if b.ndim == 1 else b.T.copy()))


def _linearize(p, q: np.ndarray, b: np.ndarray | None):
    """gn.linearize in the (T, m, m) / (T, m) layout."""
    bc = None if b is None else (b if b.ndim == 1 else b.T.copy())
    A, U, grad, C, Dg = gn.linearize(p, gn.evaluate(p, q.T.copy(), bc), bc)
    A, U, grad = A.transpose(2, 0, 1), U.transpose(2, 0, 1), grad.T
    return A, U, grad, None if C is None else C.transpose(2, 0, 1), Dg


def _state_cost(p, q, b, dx):
    """Cost after a right perturbation of every q_t (dx[:, :3]) and a bias change."""
    m = dx.shape[1]
    if m == 6:
        return _evaluate(p, _perturb(q, dx[:, :3]), b + dx[:, 3:]).cost
    if b is None:
        return _evaluate(p, _perturb(q, dx), None).cost
    return _evaluate(p, _perturb(q, dx[:-1]), b + dx[-1]).cost


@pytest.mark.parametrize(
    "options",
    [
        SolverOptions(cost="original"),
        SolverOptions(cost="full", robust_loss=None),
        SolverOptions(cost="full", robust_loss="huber", robust_scale=0.5),
        SolverOptions(cost="full", robust_loss="cauchy", robust_scale=0.5),
        SolverOptions(cost="full", bias_random_walk_rad_s2=0.01),
        SolverOptions(cost="full", gyro_scale_sigma=0.05, acc_local_std_factor=3.0),
    ],
    ids=["original", "full-l2", "full-huber", "full-cauchy", "full-random-walk", "full-scale-local"],
)
def test_normal_equation_gradient_matches_central_differences(options: SolverOptions) -> None:
    """The assembled Jᵀ W r (IRLS weights included) is the exact gradient of the cost on the manifold."""
    imu, _ = _imu(T=7, bias=(0.05, -0.02, 0.03), gyro_noise=0.2, acc_noise=0.2, seed=8)
    mask = np.zeros(7, bool)
    mask[3] = True  # one dropout step
    p, q, _, _ = problem.build_problem(imu.t_s, imu.omega_body_rad_s, imu.acc_body_g, options, mask)
    if p.bias != "none":
        p.w_rest = np.array([3.0, 0, 0, 1.0, 0, 0, 2.0])  # zero-rate pseudo-measurements on three samples
    rng = np.random.default_rng(9)
    q = _perturb(q, rng.normal(0, 0.05, (7, 3)))
    if p.bias == "constant":
        b = np.array([0.01, 0.02, -0.03])
    elif p.bias == "random_walk":
        b = rng.normal(0, 0.02, (7, 3))
    else:
        b = None
    A, U, grad, C, Dg = _linearize(p, q, b)
    if b is None or b.ndim == 2:
        g_all = grad.copy()
        zero = np.zeros_like(grad)
    else:
        g_all = np.vstack([grad, Dg[3]])
        zero = np.zeros((8, 3))
    fd = _fd_gradient(lambda d: _state_cost(p, q, b, d), zero, h=1e-6)
    if p.fix_q0:
        fd[0] = 0.0
    assert np.allclose(g_all, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
    assert np.abs(fd).max() > 0.1  # a non-trivial comparison


@pytest.mark.parametrize("random_walk", [False, True])
def test_normal_matrix_is_the_hessian_at_zero_residual(random_walk: bool) -> None:
    """With noise-free data, the true trajectory and the true bias every residual is zero, so JᵀWJ equals the
    Hessian; compare it with central differences of the analytic gradient."""
    T = 6
    bias = np.array([0.03, -0.01, 0.02])
    t, q_true, omega = _truth(T)
    acc = quat.rotate(quat.conjugate(q_true), np.array([0.0, 0.0, 1.0]))
    options = SolverOptions(
        robust_loss=None,
        acc_magnitude_sigma=None,
        bias_prior_rad_s=1e6,
        bias_random_walk_rad_s2=0.01 if random_walk else None,
    )
    p, _, _, _ = problem.build_problem(t, omega + bias, acc, options, None)
    p.q_ref = q_true[0]  # prior centred on the truth: zero residual there too
    b = np.tile(bias, (T, 1)) if random_walk else bias.copy()
    m = 6 if random_walk else 3

    def gradient(d: np.ndarray) -> np.ndarray:
        if random_walk:
            qq, bb = _perturb(q_true, d[:, :3]), b + d[:, 3:]
        else:
            qq, bb = _perturb(q_true, d[:-1]), b + d[-1]
        _, _, g, _, Dg = _linearize(p, qq, bb)
        return g.ravel() if random_walk else np.concatenate([g.ravel(), Dg[3]])

    A, U, grad, C, Dg = _linearize(p, q_true, b)
    H = _dense(A, U)
    if not random_walk:
        H = np.block([[H, C.reshape(-1, 3)], [C.reshape(-1, 3).T, Dg[:3]]])
    n = H.shape[0]
    shape = (T, 6) if random_walk else (T + 1, 3)
    h = 1e-7
    fd = np.zeros((n, n))
    for i in range(n):
        d = np.zeros(n)
        d[i] = h
        fd[:, i] = (gradient(d.reshape(shape)) - gradient(-d.reshape(shape))) / (2 * h)
    assert np.abs(grad).max() < 1e-6
    assert np.allclose(H, fd, rtol=1e-4, atol=1e-5 * np.abs(H).max())
    assert m in (3, 6)


# ---------------------------------------------------------------- solvers on synthetic data


def test_pgd_decreases_the_original_cost_and_gn_reaches_a_lower_one() -> None:
    imu, q_true = _imu(T=400, bias=(0.02, -0.01, 0.01), seed=10)
    gyro = solve(imu, "gyro")
    pgd = solve(imu, "pgd", SolverOptions(max_iterations=100, tolerance=0.0))
    gn_res = solve(imu, "gn", SolverOptions(cost="original"))
    assert pgd.iterations == 100 and len(pgd.cost_history) == 101
    assert np.all(np.diff(pgd.cost_history) <= 1e-12)
    assert pgd.final_cost < 0.7 * gyro.final_original_cost
    assert gn_res.final_original_cost <= pgd.final_original_cost
    assert gn_res.final_cost == pytest.approx(gn_res.final_original_cost, rel=1e-12)
    assert gn_res.converged and gn_res.gradient_norm < 1e-4
    # Same objective: longer PGD runs approach the GN minimum from above.
    pgd_long = solve(imu, "pgd", SolverOptions(max_iterations=300, tolerance=0.0))
    assert gn_res.final_cost <= pgd_long.final_cost < pgd.final_cost


def test_full_gn_recovers_constant_bias_and_trajectory() -> None:
    bias = (0.04, -0.03, 0.02)
    imu, q_true = _imu(T=3000, bias=bias, seed=11)
    res = solve(imu, "gn")
    assert res.converged
    assert res.bias_rad_s is not None and res.bias_rad_s.shape == (3,)
    assert np.abs(res.bias_rad_s - np.array(bias)).max() < 2e-3
    err = _err_deg(res.q_world_body, q_true)
    gyro_err = _err_deg(solve(imu, "gyro").q_world_body, q_true)
    assert err.max() < 1.0
    assert gyro_err.max() > 10.0  # the bias really hurts integration
    no_bias = solve(imu, "gn", SolverOptions(estimate_bias=False))
    assert _err_deg(no_bias.q_world_body, q_true).mean() > 2 * err.mean()


def test_initial_bias_from_gravity_without_rest_samples() -> None:
    """Without standstill, the starting bias comes from how the gravity direction turns against the gyro: close
    to the true bias, and the initial trajectory integrated with it starts at a far lower cost than b = 0."""
    bias = np.array([0.04, -0.03, 0.02])
    imu, _ = _imu(T=6000, bias=tuple(bias), seed=3)
    options = SolverOptions()
    p, q_init, _, _ = problem.build_problem(imu.t_s, imu.omega_body_rad_s, imu.acc_body_g, options, None)
    assert p.w_rest is None  # the motion never stops: no rest pseudo-measurement, no rest mean
    assert np.abs(p.b_init - bias).max() < 2.5e-3
    start = gn.evaluate(p, q_init.T.copy(), p.b_init).cost
    zero_rates = np.where(np.isfinite(imu.omega_body_rad_s), imu.omega_body_rad_s, 0.0)
    q_zero = integrate_gyro(imu.t_s, zero_rates, q0=q_init[0])
    assert start < 0.2 * gn.evaluate(p, q_zero.T.copy(), np.zeros(3)).cost


def test_full_gn_tracks_random_walk_bias() -> None:
    T = 3000
    imu, q_true = _imu(T=T, seed=12)
    drift = np.zeros((T, 3))
    drift[:, 0] = np.linspace(-0.03, 0.03, T)
    drift[:, 2] = 0.02 * np.sin(np.linspace(0, np.pi, T))
    imu = ImuSamples(imu.t_s, imu.omega_body_rad_s + drift, imu.acc_body_g)
    res = solve(imu, "gn", SolverOptions(bias_random_walk_rad_s2=0.005))
    assert res.bias_rad_s is not None and res.bias_rad_s.shape == (T, 3)
    assert np.abs(res.bias_rad_s - drift).mean() < 3e-3
    assert _err_deg(res.q_world_body, q_true).max() < 1.0


def test_robust_loss_resists_taps() -> None:
    imu, q_true = _imu(T=2000, seed=13)
    rng = np.random.default_rng(14)
    acc = imu.acc_body_g.copy()
    taps = rng.choice(2000, 60, replace=False)
    acc[taps] += rng.normal(0, 2.0, (60, 3))  # short, violent linear accelerations
    tapped = ImuSamples(imu.t_s, imu.omega_body_rad_s, acc)
    plain = solve(tapped, "gn", SolverOptions(robust_loss=None, acc_magnitude_sigma=None))
    robust = solve(tapped, "gn", SolverOptions(robust_loss="huber"))
    cauchy = solve(tapped, "gn", SolverOptions(robust_loss="cauchy"))
    e_plain = _err_deg(plain.q_world_body, q_true).max()
    assert _err_deg(robust.q_world_body, q_true).max() < 0.5 * e_plain
    assert _err_deg(cauchy.q_world_body, q_true).max() < 0.5 * e_plain


def _tilt_deg(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Angle between the gravity directions (body frame) of two orientations."""
    ez = np.array([0.0, 0.0, 1.0])
    ga, gb = quat.rotate(quat.conjugate(q_a), ez), quat.rotate(quat.conjugate(q_b), ez)
    return np.degrees(np.arccos(np.clip(np.einsum("ni,ni->n", ga, gb), -1.0, 1.0)))


def test_plain_first_step_is_dropped_when_it_raises_the_robust_cost(monkeypatch: pytest.MonkeyPatch) -> None:
    """Under a robust loss the first LM step is a plain least-squares one, kept only if it lowers the robust
    cost. With 20 % of the accelerometer samples consistently 40 deg off, the plain step leans toward them and
    raises the robust cost: it must be discarded and the robust step taken instead."""
    imu, q_true = _imu(T=2000, seed=13)
    rng = np.random.default_rng(5)
    bad = rng.random(2000) < 0.2
    off = quat.from_rotvec(np.array([np.radians(40.0), 0.0, 0.0]))
    acc = imu.acc_body_g.copy()
    acc[bad] = quat.rotate(quat.conjugate(quat.multiply(q_true[bad], off)), np.array([0.0, 0.0, 1.0]))
    tapped = ImuSamples(imu.t_s, imu.omega_body_rad_s, acc)
    costs: list[float] = []
    evaluate = gn.evaluate

    def spy(p: problem.Problem, q: np.ndarray, b: np.ndarray | None) -> gn._Eval:
        ev = evaluate(p, q, b)
        costs.append(ev.cost)
        return ev

    monkeypatch.setattr(gn, "evaluate", spy)
    options = SolverOptions(acc_magnitude_sigma=None)
    res = solve(tapped, "gn", options)
    assert costs[1] > costs[0]  # the plain candidate raised the robust cost ...
    assert res.cost_history[1] == costs[2] < costs[0]  # ... so the first kept step is the robust one
    assert np.all(np.diff(res.cost_history) <= 0.0)
    assert _tilt_deg(res.q_world_body, q_true).max() < 0.5
    plain = solve(tapped, "gn", SolverOptions(acc_magnitude_sigma=None, robust_loss=None))
    assert _tilt_deg(plain.q_world_body, q_true).max() > 4.0  # least squares alone leans toward the outliers


def test_projected_stop_needs_a_steady_contraction() -> None:
    """The projected stop fires when the next decrease, extrapolated from the last two, is below tolerance,
    only after two halvings in a row and with the last decrease within 10 x tolerance."""
    options = SolverOptions(tolerance=1e-6)
    cost = 1000.0  # tolerance x cost = 1e-3
    assert gn.projected_stop([1.0, 0.1, 0.001], cost, options) is not None  # next ~1e-5
    assert gn.projected_stop([0.1, 0.001], cost, options) is None  # needs three decreases
    assert gn.projected_stop([0.01, 0.02, 0.001], cost, options) is None  # zig-zag: no steady contraction
    assert gn.projected_stop([100.0, 10.0, 0.02], cost, options) is None  # last decrease > 10 x tolerance
    assert gn.projected_stop([1.0, 0.1, 0.04], cost, options) is None  # next ~0.016, above tolerance


@pytest.mark.parametrize("options", [SolverOptions(), SolverOptions(cost="original")])
def test_default_stop_is_close_to_the_tight_minimum(options: SolverOptions) -> None:
    """The default stopping rules (relative, predicted and projected decrease) end near the minimum: cost
    within 1e-5 (relative) and orientation within 0.01 deg of a tolerance-1e-12 solve."""
    imu, _ = _imu(T=3000, bias=(0.02, -0.01, 0.015), gyro_noise=0.01, acc_noise=0.02, seed=31)
    res = solve(imu, "gn", options)
    tight = solve(imu, "gn", SolverOptions(cost=options.cost, tolerance=1e-12, max_iterations=200))
    assert res.converged and tight.iterations > res.iterations
    assert 0.0 <= res.final_cost - tight.final_cost <= 1e-5 * tight.final_cost
    assert _err_deg(res.q_world_body, tight.q_world_body).max() < 0.01


def test_dropout_mask_bridges_a_locked_gyro() -> None:
    T = 3000
    imu, q_true = _imu(T=T, seed=15)
    omega = imu.omega_body_rad_s.copy()
    mask = np.zeros(T, bool)
    mask[1200:1400] = True  # 2 s with the gyro locked at zero
    omega[mask] = 0.0
    locked = ImuSamples(imu.t_s, omega, imu.acc_body_g)
    blind = solve(locked, "gn")
    masked = solve(locked, "gn", dropout_mask=mask)
    assert "200 gyro samples skipped" in masked.message
    # Tilt is observable: the accelerometer carries it through the gap, and it is good again afterwards.
    tilt_blind = _tilt_deg(blind.q_world_body, q_true)
    tilt_masked = _tilt_deg(masked.q_world_body, q_true)
    assert tilt_masked[mask].max() < 3.0
    assert tilt_masked.max() < 0.25 * tilt_blind.max()
    assert tilt_masked[1500:].max() < 1.0
    # Heading through the gap is not observable; the smoothness prior keeps it bounded by the true heading
    # change across the gap (the post-gap segment keeps a constant heading offset, not a drift).
    true_gap = _err_deg(q_true[1200], q_true[1400])
    err = _err_deg(masked.q_world_body, q_true)
    assert err.max() < true_gap + 5.0
    assert np.ptp(err[1600:]) < 5.0
    gyro = solve(locked, "gyro", dropout_mask=mask)
    assert _err_deg(gyro.q_world_body[1200:1401], gyro.q_world_body[1200]).max() < 1e-9


def test_progress_callback_and_result_fields() -> None:
    imu, _ = _imu(T=300, seed=16)
    calls: list[tuple[int, int, float]] = []
    res = solve(imu, "gn", SolverOptions(max_iterations=7), progress=lambda i, n, c: calls.append((i, n, c)))
    assert calls and calls[0][0] == 1 and all(n == 7 for _, n, _ in calls)
    assert len(res.cost_history) == res.iterations + 1
    assert res.final_cost == res.cost_history[-1] and res.seconds > 0
    assert res.q_world_body.shape == (300, 4)
    dots = np.einsum("ni,ni->n", res.q_world_body[1:], res.q_world_body[:-1])
    assert np.all(dots > 0)  # sign-continuous


def test_zero_iterations_report_the_robust_gradient() -> None:
    """With max_iterations=0 the gradient norm is that of the minimised (robust) cost at the start, not of
    the plain least-squares linearisation the first step would use."""
    imu, _ = _imu(T=300, bias=(0.02, 0.0, 0.0), seed=16)
    options = SolverOptions(max_iterations=0)
    res = solve(imu, "gn", options)
    p, q, _, _ = problem.build_problem(imu.t_s, imu.omega_body_rad_s, imu.acc_body_g, options, None)
    b = gn.initial_bias_state(p, q.shape[0])
    _, _, grad, _, Dg = gn.linearize(p, gn.evaluate(p, q.T.copy(), b), b, hessian=False)
    assert res.iterations == 0 and len(res.cost_history) == 1
    assert np.isclose(res.gradient_norm, gn._gradient_norm(grad, Dg[3]), rtol=1e-12)


def test_solve_rejects_bad_input() -> None:
    imu, _ = _imu(T=50)
    with pytest.raises(OrientrackError, match="expected solver"):
        solve(imu, "ekf")
    with pytest.raises(OrientrackError, match="expected cost"):
        solve(imu, "gn", SolverOptions(cost="fancy"))
    with pytest.raises(OrientrackError, match="expected robust_loss"):
        solve(imu, "gn", SolverOptions(robust_loss="tukey"))
    with pytest.raises(OrientrackError, match="acc_noise_g > 0"):
        solve(imu, "gn", SolverOptions(acc_noise_g=0.0))
    with pytest.raises(OrientrackError, match="dropout_mask"):
        solve(imu, "gn", dropout_mask=np.zeros(49, bool))
    bad = ImuSamples(imu.t_s[::-1].copy(), imu.omega_body_rad_s, imu.acc_body_g)
    with pytest.raises(OrientrackError, match="strictly increasing"):
        solve(bad, "gn")


def test_degenerate_samples_are_skipped_and_counted() -> None:
    imu, q_true = _imu(T=600, seed=17)
    acc = imu.acc_body_g.copy()
    omega = imu.omega_body_rad_s.copy()
    acc[100] = 0.0
    acc[200] = np.nan
    omega[300] = np.nan
    res = solve(ImuSamples(imu.t_s, omega, acc), "gn")
    assert np.isfinite(res.q_world_body).all() and np.isfinite(res.final_cost)
    assert "2 accelerometer samples skipped" in res.message and "1 gyro samples skipped" in res.message
    assert _err_deg(res.q_world_body, q_true).max() < 1.0


@pytest.mark.parametrize(
    "options", [SolverOptions(), SolverOptions(cost="original"), SolverOptions(robust_loss=None)]
)
def test_chunked_passes_match_a_single_chunk(options: SolverOptions, monkeypatch: pytest.MonkeyPatch) -> None:
    """evaluate, linearize, the gradient-only path, to_band and a whole solve work in chunks of samples; tiny
    chunks (boundaries everywhere, a short last chunk) must give what one chunk gives, up to rounding."""
    imu, _ = _imu(T=53, bias=(0.05, -0.02, 0.03), gyro_noise=0.05, acc_noise=0.05, seed=21)
    mask = np.zeros(53, bool)
    mask[20:24] = True  # a dropout across a chunk boundary

    def run() -> tuple:
        p, q, _, _ = problem.build_problem(imu.t_s, imu.omega_body_rad_s, imu.acc_body_g, options, mask)
        b = None if p.bias == "none" else p.b_init + 0.01
        qc = q.T.copy()
        ev = gn.evaluate(p, qc, b)
        lin = gn.linearize(p, ev, b)
        grad_only = gn.linearize(p, ev, b, hessian=False)
        ab = banded.to_band(lin[0], lin[1], diag_scale=1.5)
        res = solve(imu, "gn", options, dropout_mask=mask)
        return (
            ev.cost,
            ev.e,
            ev.r,
            ev.irls,
            lin,
            grad_only[2],
            grad_only[4],
            ab,
            res.final_cost,
            res.q_world_body,
        )

    whole = run()
    monkeypatch.setattr(gn, "_CHUNK", 7)
    monkeypatch.setattr(banded, "_CHUNK_ENTRIES", 15)  # 5 samples of 3x3 blocks
    chunked = run()
    assert np.isclose(chunked[0], whole[0], rtol=1e-13)
    for a, b in zip(chunked[1:4], whole[1:4], strict=True):
        assert np.allclose(a, b, rtol=1e-12, atol=1e-15)
    for a, b in zip(chunked[4], whole[4], strict=True):
        assert (a is None) == (b is None)
        if a is not None:
            assert np.allclose(a, b, rtol=1e-11, atol=1e-9 * np.abs(b).max())
    for a, b in zip(chunked[5:8], whole[5:8], strict=True):
        assert (a is None) == (b is None)
        if a is not None:
            assert np.allclose(a, b, rtol=1e-11, atol=1e-9 * np.abs(b).max())
    A, _, _, _, _ = whole[4]
    assert np.allclose(whole[7][0, 0::3], 1.5 * A[0, 0])  # the damped diagonal
    assert np.isclose(chunked[8], whole[8], rtol=1e-10)
    assert np.allclose(chunked[9], whole[9], atol=1e-9)


@pytest.mark.parametrize("random_walk", [None, 0.01])
def test_gradient_only_path_matches_full_linearization(random_walk: float | None) -> None:
    imu, _ = _imu(T=9, bias=(0.05, -0.02, 0.03), gyro_noise=0.2, acc_noise=0.2, seed=18)
    p, q, _, _ = problem.build_problem(
        imu.t_s,
        imu.omega_body_rad_s,
        imu.acc_body_g,
        SolverOptions(bias_random_walk_rad_s2=random_walk),
        None,
    )
    q = _perturb(q, np.random.default_rng(19).normal(0, 0.05, (9, 3)))
    b = np.array([0.01, 0.02, -0.03]) if random_walk is None else np.full((3, 9), 0.01)
    ev = gn.evaluate(p, q.T.copy(), b)
    full = gn.linearize(p, ev, b)
    fast = gn.linearize(p, ev, b, hessian=False)
    assert np.allclose(full[2], fast[2], rtol=1e-12, atol=1e-9)
    if random_walk is None:
        assert np.allclose(full[4][3], fast[4][3], rtol=1e-12, atol=1e-9)


# ---------------------------------------------------------------- real data


def _ece276a_set1(require_data, n_samples: int = 3000) -> tuple[ImuSamples, np.ndarray, np.ndarray]:
    """First n_samples of ECE276A set 1 (datasheet calibration, biases from the first second) and the VICON
    R_world_body closest in the past for each sample, with a validity mask."""
    import pickle

    imu_path = require_data("ece276a/trainset/imu/imuRaw1.p")
    vicon_path = require_data("ece276a/trainset/vicon/viconRot1.p")
    with open(imu_path, "rb") as f:
        raw = np.asarray(pickle.load(f), dtype=float)[:, :n_samples]
    with open(vicon_path, "rb") as f:
        vicon = pickle.load(f, encoding="latin1")
    t = raw[0]
    acc_c, gyro_c = raw[1:4].T, raw[4:7].T
    static = t - t[0] < 1.0
    acc_scale = 3.3 / 1023 / 0.300
    gyro_scale = np.deg2rad(3.3 / 1023 / 3.33e-3)
    acc = (acc_c - (acc_c[static].mean(axis=0) - np.array([0.0, 0.0, 1.0]) / acc_scale)) * acc_scale
    omega = (gyro_c - gyro_c[static].mean(axis=0)) * gyro_scale
    tv = np.asarray(vicon["ts"]).ravel()
    Rv = np.moveaxis(np.asarray(vicon["rots"]), -1, 0)
    k = np.searchsorted(tv, t, side="right") - 1
    R_true = Rv[np.clip(k, 0, len(tv) - 1)]
    ok = (k >= 0) & np.isfinite(R_true).all(axis=(1, 2))
    return ImuSamples(t - t[0], omega, acc, source="imuRaw1.p"), R_true, ok


def _tilt_rms_deg(q: np.ndarray, R_true: np.ndarray, ok: np.ndarray) -> float:
    up_est = quat.to_matrix(q)[:, 2, :]
    c = np.clip(np.sum(up_est * R_true[:, 2, :], axis=-1), -1.0, 1.0)
    return float(np.sqrt(np.mean(np.degrees(np.arccos(c[ok])) ** 2)))


def test_real_ece276a_set1_gn_beats_pgd_and_tracks_tilt(require_data) -> None:
    """Set 1, first 3000 samples (~29 s). Measured: original cost gyro 85.4, PGD-50 ~60, GN 6.8; tilt RMS vs
    VICON gyro 13.1 deg, GN full 3.3 deg."""
    imu, R_true, ok = _ece276a_set1(require_data)
    gyro = solve(imu, "gyro")
    pgd = solve(imu, "pgd", SolverOptions(max_iterations=50, tolerance=0.0))
    gn_orig = solve(imu, "gn", SolverOptions(cost="original"))
    assert gn_orig.converged
    assert gn_orig.final_original_cost <= pgd.final_original_cost < gyro.final_original_cost
    assert gn_orig.final_original_cost < 10.0
    full = solve(imu, "gn")
    tilt_gyro = _tilt_rms_deg(gyro.q_world_body, R_true, ok)
    tilt_full = _tilt_rms_deg(full.q_world_body, R_true, ok)
    assert tilt_full < 5.0
    assert tilt_full < 0.5 * tilt_gyro


@pytest.mark.parametrize("bias", [0.0, 0.05])
def test_detect_rest_finds_standstill_and_ignores_locked_gyro_and_slow_turns(bias) -> None:
    """Standstills are found whether or not the gyro carries a bias (0.05 rad/s on every axis: a log in rad/s
    whose bias was never removed; tested against zero, none was); a lock-up (flat gyro, moving accelerometer) is
    not a rest, and neither is a slow steady turn, whose flat rates sit at another level than the rests'."""
    rng = np.random.default_rng(20)
    T = 1200
    t = np.arange(T) / RATE_HZ
    omega = rng.normal(0, 0.005, (T, 3)) + bias
    acc = np.tile([0.0, 0.0, 1.0], (T, 1)) + rng.normal(0, 0.003, (T, 3))
    omega[400:600, 2] = 1.0  # rotating
    acc[700:900] += 0.2 * np.sin(np.arange(200) / 5.0)[:, None]  # moving with a locked gyro
    omega[700:900] = 0.0
    omega[1000:1100, 2] += 0.1  # a slow steady turn about z: flat rates, still accelerometer
    rest = detect_rest(t, omega, acc)
    assert rest[:400].all() and rest[600:700].all() and rest[900:1000].all() and rest[1100:].all()
    assert not rest[400:600].any() and not rest[700:900].any() and not rest[1000:1100].any()
    assert not detect_rest(t, omega, acc, invalid=np.ones(T, bool)).any()


def test_a_bias_left_in_a_calibrated_log_is_found_at_its_rests() -> None:
    """GN on rates carrying 0.03 rad/s per axis, with standstills at the start and the end: the bias state
    takes it (the zero-mean bias prior alone held it near zero) and the heading stays."""
    T = 4000
    t = np.arange(T) / RATE_HZ
    moving = (t > 5.0) & (t < 35.0)
    yaw = np.where(moving, 0.8 * (1 - np.cos(2 * np.pi * 0.1 * (t - 5.0))), 0.0)
    roll = np.where(moving, 0.3 * np.sin(2 * np.pi * 0.07 * (t - 5.0)), 0.0)
    q_true = quat.from_rotvec(np.stack([roll, np.zeros(T), yaw], -1))
    omega = np.zeros((T, 3))
    omega[:-1] = quat.to_rotvec(quat.multiply(quat.conjugate(q_true[:-1]), q_true[1:])) * RATE_HZ
    rng = np.random.default_rng(23)
    g_body = quat.rotate(quat.conjugate(q_true), np.array([0.0, 0.0, 1.0]))
    bias = np.array([0.03, -0.03, 0.03])
    imu = ImuSamples(t, omega + bias + rng.normal(0, 0.005, (T, 3)), g_body + rng.normal(0, 0.005, (T, 3)))
    res = solve(imu, "gn")
    np.testing.assert_allclose(res.bias_rad_s, bias, atol=2e-3)
    assert _err_deg(res.q_world_body, q_true).max() < 1.0


def test_rest_pseudo_measurement_recovers_the_bias_along_gravity() -> None:
    """A level body turning only about z: the z bias is invisible to the accelerometer, so only the
    standstill at the start can reveal it (and with it the heading)."""
    T = 3000
    t = np.arange(T) / RATE_HZ
    yaw = np.where(t < 3.0, 0.0, 0.8 * (1 - np.cos(2 * np.pi * 0.1 * (t - 3.0))))
    q_true = quat.from_rotvec(np.stack([np.zeros(T), np.zeros(T), yaw], -1))
    omega = np.zeros((T, 3))
    omega[:-1] = quat.to_rotvec(quat.multiply(quat.conjugate(q_true[:-1]), q_true[1:])) * RATE_HZ
    rng = np.random.default_rng(21)
    bias = np.array([0.0, 0.0, 0.01])
    imu = ImuSamples(
        t,
        omega + bias + rng.normal(0, 0.005, (T, 3)),
        np.tile([0.0, 0.0, 1.0], (T, 1)) + rng.normal(0, 0.005, (T, 3)),
    )
    with_rest = solve(imu, "gn")
    without = solve(imu, "gn", SolverOptions(rest_detection=False))
    assert abs(with_rest.bias_rad_s[2] - bias[2]) < 1e-3
    assert abs(without.bias_rad_s[2] - bias[2]) > 5e-3
    assert _err_deg(with_rest.q_world_body, q_true).max() < 0.5 * _err_deg(without.q_world_body, q_true).max()


def test_backward_gyro_timing_matches_sensors_that_report_the_past_interval() -> None:
    imu, q_true = _imu(T=1500, gyro_noise=0.0, acc_noise=0.002, seed=22)
    late = np.concatenate(
        [imu.omega_body_rad_s[:1], imu.omega_body_rad_s[:-1]], axis=0
    )  # ω_{t+1} spans [t, t+1]
    shifted = ImuSamples(imu.t_s, late, imu.acc_body_g)
    backward = solve(shifted, "gn", SolverOptions(gyro_timing="backward"))
    forward = solve(shifted, "gn", SolverOptions(gyro_timing="forward"))
    assert _err_deg(backward.q_world_body, q_true).max() < 0.5 * _err_deg(forward.q_world_body, q_true).max()
    with pytest.raises(OrientrackError, match="expected gyro_timing"):
        solve(shifted, "gn", SolverOptions(gyro_timing="centred"))


def test_gyro_scale_sigma_weights_fast_steps_less_and_rescues_a_miscalibrated_gyro() -> None:
    """σ_t² = σ_ω² + (s ‖ω̄_t‖)²: with a gyro 10 % too sensitive (a datasheet calibration), trusting fast
    steps less lets the accelerometer hold the tilt."""
    imu, q_true = _imu(T=3000, seed=31)
    scaled = ImuSamples(imu.t_s, 1.1 * imu.omega_body_rad_s, imu.acc_body_g, source="synthetic")
    base = SolverOptions(gyro_noise_rad_s=0.005, estimate_bias=False)
    p0, _, _, _ = problem.build_problem(scaled.t_s, scaled.omega_body_rad_s, scaled.acc_body_g, base, None)
    opt = SolverOptions(gyro_noise_rad_s=0.005, estimate_bias=False, gyro_scale_sigma=0.05)
    p1, _, _, _ = problem.build_problem(scaled.t_s, scaled.omega_body_rad_s, scaled.acc_body_g, opt, None)
    assert np.allclose(p0.w_gyro, 1.0 / (0.005 * np.diff(imu.t_s)) ** 2)
    assert np.all(p1.w_gyro <= p0.w_gyro) and np.median(p1.w_gyro) < 0.2 * np.median(p0.w_gyro)
    err0 = _err_deg(solve(scaled, "gn", base).q_world_body, q_true).mean()
    err1 = _err_deg(solve(scaled, "gn", opt).q_world_body, q_true).mean()
    assert err1 < 0.6 * err0  # 10.9 -> 5.7 deg (the heading drift of the scale error is unobservable)
    with pytest.raises(OrientrackError, match="gyro_scale_sigma >= 0"):
        solve(imu, "gn", SolverOptions(gyro_scale_sigma=-0.1))


def test_acc_local_std_factor_distrusts_a_vibrating_accelerometer() -> None:
    """Zero-mean vibration on the accelerometer (0.3 g at 40 Hz for 10 s): inflating σ_a by the local spread
    keeps it from dragging the tilt, and costs the quiet samples far less weight."""
    imu, q_true = _imu(T=3000, seed=32)
    acc = imu.acc_body_g.copy()
    t = imu.t_s
    shake = (t > 5.0) & (t < 15.0)
    acc[shake] += 0.3 * np.sign(np.sin(2 * np.pi * 40.0 * t[shake]))[:, None] * np.array([1.0, -0.5, 0.3])
    shaken = ImuSamples(t, imu.omega_body_rad_s, acc, source="synthetic")
    base = SolverOptions(
        gyro_noise_rad_s=0.02, estimate_bias=False, acc_magnitude_sigma=None, robust_loss=None
    )
    opt = SolverOptions(
        gyro_noise_rad_s=0.02, estimate_bias=False, acc_magnitude_sigma=None, robust_loss=None,
        acc_local_std_factor=3.0,
    )  # fmt: skip
    p0, _, _, _ = problem.build_problem(t, shaken.omega_body_rad_s, acc, base, None)
    p1, _, _, _ = problem.build_problem(t, shaken.omega_body_rad_s, acc, opt, None)
    quiet = (t > 20.0) & (t < 29.0)
    ratio_quiet = np.median(p1.w_acc[quiet] / p0.w_acc[quiet])  # the sensor noise itself counts a little
    assert ratio_quiet > 0.15
    assert np.median(p1.w_acc[shake] / p0.w_acc[shake]) < 0.02 * ratio_quiet
    err0 = _err_deg(solve(shaken, "gn", base).q_world_body, q_true)[shake].mean()
    err1 = _err_deg(solve(shaken, "gn", opt).q_world_body, q_true)[shake].mean()
    assert err1 < 0.5 * err0
    with pytest.raises(OrientrackError, match="acc_local_std_factor >= 0"):
        solve(imu, "gn", SolverOptions(acc_local_std_factor=-1.0))
