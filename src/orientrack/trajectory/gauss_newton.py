"""Levenberg-Marquardt on (SO(3))^T (right perturbations), with an O(T) block-tridiagonal normal solve.

Residuals (see :mod:`orientrack.trajectory.cost`), all optional pieces used by the "full" cost only:

    gyro      e_t = Log(q_{t+1}* q_t Exp((ω_t - b_t) Δt_t)),      weight 1/(σ_ω Δt_t)²
    dropout   e_t = Log(q_{t+1}* q_t)  over invalid gyro samples,  weight 1/(σ_drop Δt_t)²
    gravity   r_t = â_t - R_t^T e_z,  robust ρ(‖r_t‖/σ_t) via IRLS, σ_t² = σ_a² + (κ(‖a_t‖ - 1))²
    q_0 prior Λ^{1/2} Log(q_ref* q_0), Λ = n nᵀ/σ_h² + (I - n nᵀ)/σ_tilt², n = R_ref^T e_z (heading axis)
    bias      b/σ_b (constant), or b_0/σ_b and (b_{t+1} - b_t)/(σ_rw √Δt_t) (random walk)

With cost="original" every weight is 1, the accelerometer is used raw, q_0 = identity is held fixed and
there is no bias: the objective is exactly :func:`orientrack.trajectory.cost.original_cost`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from orientrack import quat
from orientrack.so3 import right_jacobian_inv
from orientrack.trajectory import banded
from orientrack.trajectory.cost import (
    _hat,
    _jr_coeffs,
    _jr_inv_coeff,
    gravity_direction_to_quat,
    gravity_residuals,
    gyro_residuals,
    robust_rho_weight,
)
from orientrack.trajectory.integrate import integrate_gyro
from orientrack.trajectory.options import SolverOptions

Array = NDArray[np.float64]

_MAX_DAMPING = 1e12


@dataclass
class _Problem:
    dt: Array  # (T-1,)
    omega: Array  # (T, 3), invalid samples zeroed
    gyro_valid: Array  # (T-1,) bool
    w_gyro: Array  # (T-1,)
    acc: Array  # (T, 3)
    w_acc: Array  # (T,) 1/σ_t², 0 where skipped
    loss: str | None
    loss_scale: float
    fix_q0: bool
    q_ref: Array | None  # (4,) prior mean of q_0
    prior_info: Array | None  # (3, 3) Λ
    bias: str  # "none" | "constant" | "random_walk"
    bias_info: float  # 1/σ_b²
    w_rw: Array | None  # (T-1,)


@dataclass
class _Eval:
    cost: float
    phi: Array
    e: Array
    step: Array
    r: Array
    g_body: Array
    irls: Array
    e_prior: Array | None


def build_problem(
    t_s: Array, omega: Array, acc: Array, options: SolverOptions, dropout_mask: Array | None
) -> tuple[_Problem, Array, int, int]:
    """Residual weights, masks and the initial trajectory. Returns (problem, q_init, n_gyro_skip, n_acc_skip)."""
    T = t_s.shape[0]
    dt = np.diff(t_s)
    finite_w = np.all(np.isfinite(omega), axis=-1)
    gyro_ok = finite_w[:-1].copy()
    if dropout_mask is not None:
        gyro_ok &= ~dropout_mask[:-1]
    omega_eff = np.where(finite_w[:, None], omega, 0.0)
    if dropout_mask is not None:
        omega_eff[dropout_mask] = 0.0
    acc_norm = np.linalg.norm(acc, axis=-1)
    acc_ok = np.isfinite(acc_norm) & (acc_norm > 1e-6)
    acc_safe = np.where(acc_ok[:, None], acc, 0.0)
    n_gyro_skip = int(np.sum(~gyro_ok))
    n_acc_skip = int(np.sum(~acc_ok))
    if options.cost == "original":
        # Dropout steps keep weight 1 with φ = 0 ("no rotation"), exactly what integrate_gyro assumes.
        # Non-finite readings were zeroed; they count like any other sample, as in original_cost.
        w_acc = np.ones(T)
        w_acc[0] = 0.0
        problem = _Problem(
            dt=dt, omega=omega_eff, gyro_valid=np.ones(T - 1, bool), w_gyro=np.ones(T - 1), acc=acc_safe,
            w_acc=w_acc, loss=None, loss_scale=1.0, fix_q0=True, q_ref=None, prior_info=None, bias="none",
            bias_info=0.0, w_rw=None,
        )  # fmt: skip
        q_init = integrate_gyro(t_s, omega_eff)
        return problem, q_init, n_gyro_skip, n_acc_skip

    sigma_w = options.gyro_noise_rad_s * dt
    sigma_d = options.dropout_rate_sigma_rad_s * dt
    w_gyro = np.where(gyro_ok, 1.0 / sigma_w**2, 1.0 / sigma_d**2)
    acc_unit = np.where(acc_ok[:, None], acc_safe / np.where(acc_ok, acc_norm, 1.0)[:, None], 0.0)
    var = np.full(T, options.acc_noise_g**2)
    if options.acc_magnitude_sigma is not None:
        dev = np.where(acc_ok, acc_norm - 1.0, 0.0)
        var = var + (options.acc_magnitude_sigma * dev) ** 2
    w_acc = np.where(acc_ok, 1.0 / var, 0.0)
    first = int(np.argmax(acc_ok)) if acc_ok.any() else 0
    q_ref = gravity_direction_to_quat(acc_safe[first]) if acc_ok.any() else quat.identity()
    n = quat.rotate(quat.conjugate(q_ref), np.array([0.0, 0.0, 1.0]))
    nn = np.outer(n, n)
    info = nn / options.heading_prior_rad**2 + (np.eye(3) - nn) / options.tilt_prior_rad**2
    if not options.estimate_bias:
        bias = "none"
    elif options.bias_random_walk_rad_s2 is None:
        bias = "constant"
    else:
        bias = "random_walk"
    w_rw = None
    if bias == "random_walk":
        w_rw = 1.0 / (options.bias_random_walk_rad_s2**2 * dt)
    problem = _Problem(
        dt=dt, omega=omega_eff, gyro_valid=gyro_ok, w_gyro=w_gyro, acc=acc_unit, w_acc=w_acc,
        loss=options.robust_loss, loss_scale=options.robust_scale, fix_q0=False, q_ref=q_ref, prior_info=info,
        bias=bias, bias_info=1.0 / options.bias_prior_rad_s**2, w_rw=w_rw,
    )  # fmt: skip
    q_init = integrate_gyro(t_s, omega_eff, q0=q_ref, dropout_mask=None)
    return problem, q_init, n_gyro_skip, n_acc_skip


def _phi(p: _Problem, b: Array | None) -> Array:
    if b is None:
        rate = p.omega[:-1]
    elif b.ndim == 1:
        rate = p.omega[:-1] - b
    else:
        rate = p.omega[:-1] - b[:-1]
    phi = rate * p.dt[:, None]
    if not p.gyro_valid.all():
        phi[~p.gyro_valid] = 0.0
    return phi


def evaluate(p: _Problem, q: Array, b: Array | None) -> _Eval:
    """Residuals and the robust cost at (q, b)."""
    phi = _phi(p, b)
    e, step = gyro_residuals(q, phi)
    cost = 0.5 * float(np.dot(p.w_gyro, np.einsum("ni,ni->n", e, e)))
    r, g_body = gravity_residuals(q, p.acc)
    r2 = np.einsum("ni,ni->n", r, r)
    if p.loss is None:
        irls = np.ones_like(r2)
        cost += 0.5 * float(np.dot(p.w_acc, r2))
    else:
        s = np.sqrt(r2 * p.w_acc)
        rho, irls = robust_rho_weight(s, p.loss, p.loss_scale)
        cost += float(np.sum(rho))
    e_prior = None
    if p.q_ref is not None and p.prior_info is not None:
        e_prior = quat.to_rotvec(quat.multiply(quat.conjugate(p.q_ref), q[0]))
        cost += 0.5 * float(e_prior @ p.prior_info @ e_prior)
    if b is not None:
        b0 = b if b.ndim == 1 else b[0]
        cost += 0.5 * p.bias_info * float(b0 @ b0)
        if b.ndim == 2 and p.w_rw is not None:
            db = np.diff(b, axis=0)
            cost += 0.5 * float(np.dot(p.w_rw, np.einsum("ni,ni->n", db, db)))
    return _Eval(cost, phi, e, step, r, g_body, irls, e_prior)


def _tr(M: Array) -> Array:
    return np.swapaxes(M, -1, -2)


def _gyro_blocks(e: Array, step: Array) -> tuple[Array, Array, Array, Array, Array, Array]:
    """Closed forms of the gyro blocks of JᵀJ and Jᵀe (unit weight), from M = J_r^{-1}(e).

    With J_a = M R_Eᵀ, J_b = -Mᵀ (:func:`gyro_jacobians`), E = hat(e), θ = |e|, M = I + E/2 + cE²:
    Me = Mᵀe = e;  MᵀM = MMᵀ = (1 - κθ²) I + κ eeᵀ with κ = 2c - 1/4 - c²θ²;
    (Mᵀ)² = I - αE + βE² with α = 1 - cθ², β = 2c + 1/4 - c²θ².
    Returns R_E (N,3,3), R_E e (N,3), the scalars 1 - κθ², κ, and J_aᵀJ_b (N,3,3), c (N,).
    """
    theta2 = np.einsum("ni,ni->n", e, e)
    c = _jr_inv_coeff(np.sqrt(theta2))
    kappa = 2.0 * c - 0.25 - c * c * theta2
    alpha = 1.0 - c * theta2
    beta = 2.0 * c + 0.25 - c * c * theta2
    R = quat.to_matrix(step)
    Re = np.einsum("nij,nj->ni", R, e)
    # J_aᵀ J_b = -R_E (Mᵀ)² = -[(1 - βθ²) R_E - α R_E E + β (R_E e) eᵀ]
    RE = R @ _hat(e)
    B = -(
        (1.0 - beta * theta2)[:, None, None] * R
        - alpha[:, None, None] * RE
        + beta[:, None, None] * (Re[:, :, None] * e[:, None, :])
    )
    return R, Re, 1.0 - kappa * theta2, kappa, B, c


def linearize(
    p: _Problem, ev: _Eval, b: Array | None
) -> tuple[Array, Array, Array, Array | None, Array | None]:
    """Normal equations H δ = -g in block form (weights and IRLS weights applied).

    Returns:
        diag (T, m, m), upper (T-1, m, m), grad (T, m) [m = 3, or 6 with a random-walk bias], and for a
        constant bias the border C (T, 3, 3) and corner/bias gradient packed as (4, 3) [D; g_b]; else None.
    """
    T = ev.r.shape[0]
    e = ev.e
    R, Re, iso, kappa, JaJb, c = _gyro_blocks(e, ev.step)
    w = p.w_gyro
    eye = np.eye(3)
    A = np.zeros((T, 3, 3))
    A[:-1] += (w * iso)[:, None, None] * eye + (w * kappa)[:, None, None] * (Re[:, :, None] * Re[:, None, :])
    A[1:] += (w * iso)[:, None, None] * eye + (w * kappa)[:, None, None] * (e[:, :, None] * e[:, None, :])
    B = w[:, None, None] * JaJb
    grad = np.zeros((T, 3))
    grad[:-1] += w[:, None] * Re
    grad[1:] -= w[:, None] * e
    # Gravity: J = -hat(g), JᵀJ = |g|² I - g gᵀ, Jᵀ r = g × r.
    wa = p.w_acc * ev.irls
    g = ev.g_body
    A += (wa * np.einsum("ni,ni->n", g, g))[:, None, None] * eye - wa[:, None, None] * (
        g[:, :, None] * g[:, None, :]
    )
    grad += wa[:, None] * np.cross(g, ev.r)
    if ev.e_prior is not None and p.prior_info is not None:
        Jp = right_jacobian_inv(ev.e_prior)
        A[0] += Jp.T @ p.prior_info @ Jp
        grad[0] += Jp.T @ (p.prior_info @ ev.e_prior)
    if p.fix_q0:
        A[0] = eye
        B[0] = 0.0
        grad[0] = 0.0
    if b is None:
        return A, B, grad, None, None
    # ∂e/∂b = -M J_r(φ) Δt on valid gyro samples (dropout residuals do not see the bias).
    wdt = w * p.dt * p.gyro_valid
    a_c, b_c = _jr_coeffs(np.linalg.norm(ev.phi, axis=-1))
    P = _hat(ev.phi)
    Jr = eye - a_c[:, None, None] * P + b_c[:, None, None] * (P @ P)
    E = _hat(e)
    M = eye + 0.5 * E + c[:, None, None] * (E @ E)
    NJr = iso[:, None, None] * Jr + kappa[:, None, None] * (
        e[:, :, None] * np.einsum("nki,nk->ni", Jr, e)[:, None, :]
    )
    C_a = -wdt[:, None, None] * (R @ NJr)  # J_aᵀ W J_β (δ_t with b)
    C_b = wdt[:, None, None] * (M @ (M @ Jr))  # J_bᵀ W J_β (δ_{t+1} with b)
    D_t = (wdt * p.dt)[:, None, None] * np.einsum("nki,nkj->nij", Jr, NJr)
    g_t = -wdt[:, None] * np.einsum("nki,nk->ni", Jr, e)
    if b.ndim == 1:
        C = np.zeros((T, 3, 3))
        C[:-1] += C_a
        C[1:] += C_b
        D = D_t.sum(axis=0) + p.bias_info * eye
        g_b = g_t.sum(axis=0) + p.bias_info * b
        return A, B, grad, C, np.vstack([D, g_b])
    # Random walk: per-sample 6x6 blocks [δ_t, b_t].
    assert p.w_rw is not None
    A6 = np.zeros((T, 6, 6))
    U6 = np.zeros((T - 1, 6, 6))
    g6 = np.zeros((T, 6))
    A6[:, :3, :3] = A
    U6[:, :3, :3] = B
    g6[:, :3] = grad
    A6[:-1, :3, 3:] = C_a
    A6[:-1, 3:, :3] = _tr(C_a)
    A6[:-1, 3:, 3:] = D_t
    U6[:, 3:, :3] = _tr(C_b)
    g6[:-1, 3:] = g_t
    A6[:-1, 3:, 3:] += p.w_rw[:, None, None] * eye
    A6[1:, 3:, 3:] += p.w_rw[:, None, None] * eye
    U6[:, 3:, 3:] = -p.w_rw[:, None, None] * eye
    db = np.diff(b, axis=0) * p.w_rw[:, None]
    g6[:-1, 3:] -= db
    g6[1:, 3:] += db
    A6[0, 3:, 3:] += p.bias_info * eye
    g6[0, 3:] += p.bias_info * b[0]
    return A6, U6, g6, None, None


def _solve_step(
    A: Array, U: Array, grad: Array, C: Array | None, Dg: Array | None, damping: float
) -> tuple[Array, Array | None]:
    ab = banded.to_band(A, U)
    ab[0] *= 1.0 + damping
    rhs = -grad.reshape(-1)
    if C is None:
        return banded.solve_band(ab, rhs).reshape(grad.shape), None
    assert Dg is not None
    D = Dg[:3] + damping * np.diag(np.diag(Dg[:3]))
    border = C.reshape(-1, 3)
    dx, db = banded.solve_bordered(ab, border, D, rhs, -Dg[3])
    return dx.reshape(grad.shape), db


def _gradient_norm(grad: Array, Dg: Array | None) -> float:
    total = float(np.sum(grad * grad))
    if Dg is not None:
        total += float(np.sum(Dg[3] ** 2))
    return float(np.sqrt(total))


def _retract(q: Array, b: Array | None, dx: Array, db: Array | None) -> tuple[Array, Array | None]:
    if dx.shape[1] == 6:
        assert b is not None
        return quat.normalize(quat.multiply(q, quat.from_rotvec(dx[:, :3]))), b + dx[:, 3:]
    q_new = quat.normalize(quat.multiply(q, quat.from_rotvec(dx)))
    if b is None:
        return q_new, None
    assert db is not None
    return q_new, b + db


def levenberg_marquardt(
    p: _Problem,
    q_init: Array,
    options: SolverOptions,
    progress: Callable[[int, int, float], None] | None = None,
) -> dict:
    """Run LM from q_init. Returns a dict of the SolveResult fields it determines."""
    start = time.perf_counter()
    max_it = options.max_iterations if options.max_iterations is not None else 50
    T = q_init.shape[0]
    q = q_init.copy()
    if p.bias == "constant":
        b: Array | None = np.zeros(3)
    elif p.bias == "random_walk":
        b = np.zeros((T, 3))
    else:
        b = None
    ev = evaluate(p, q, b)
    history = [ev.cost]
    damping = options.initial_damping
    converged = False
    message = f"reached max_iterations={max_it}"
    it = 0
    lin = linearize(p, ev, b)
    while it < max_it:
        A, U, grad, C, Dg = lin
        scale = 1.0 + ev.cost
        if np.max(np.abs(grad)) <= options.gradient_tolerance * scale:
            converged = True
            message = "gradient below tolerance"
            break
        it += 1
        accepted = False
        while damping <= _MAX_DAMPING:
            dx, db = _solve_step(A, U, grad, C, Dg, damping)
            q_new, b_new = _retract(q, b, dx, db)
            ev_new = evaluate(p, q_new, b_new)
            if np.isfinite(ev_new.cost) and ev_new.cost <= ev.cost:
                accepted = True
                break
            damping *= 10.0
        if not accepted:
            message = "no decrease even with the largest damping (at a minimum up to rounding)"
            converged = True
            history.append(ev.cost)
            break
        decrease = ev.cost - ev_new.cost
        step_max = float(np.max(np.abs(dx)))
        if db is not None:
            step_max = max(step_max, float(np.max(np.abs(db))))
        old_cost = ev.cost
        q, b, ev = q_new, b_new, ev_new
        damping = max(damping / 10.0, 1e-15)
        history.append(ev.cost)
        if progress is not None:
            progress(it, max_it, ev.cost)
        lin = linearize(p, ev, b)
        if decrease <= options.tolerance * old_cost:
            converged = True
            message = f"relative cost decrease {decrease / max(old_cost, 1e-300):.2g} below tolerance"
            break
        if step_max <= options.step_tolerance:
            converged = True
            message = f"step {step_max:.2g} rad below tolerance"
            break
    gnorm = _gradient_norm(lin[2], lin[4])
    seconds = time.perf_counter() - start
    return {
        "q_world_body": q,
        "bias_rad_s": b,
        "cost_history": np.asarray(history),
        "iterations": it,
        "gradient_norm": gnorm,
        "seconds": seconds,
        "converged": converged,
        "message": message,
    }
