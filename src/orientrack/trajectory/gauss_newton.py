"""Levenberg-Marquardt on (SO(3))^T (right perturbations), with an O(T) block-tridiagonal normal solve.

Residuals (see :mod:`orientrack.trajectory.cost`), all optional pieces used by the "full" cost only:

    gyro      e_t = Log(q_{t+1}* q_t Exp((ω_t - b_t) Δt_t)),      weight 1/(σ_t Δt_t)², σ_t² = σ_ω² + (s‖ω_t‖)²
    dropout   e_t = Log(q_{t+1}* q_t)  over invalid gyro samples,  weight 1/(σ_drop Δt_t)²
    gravity   r_t = â_t - R_t^T e_z,  robust ρ(‖r_t‖/σ_t) via IRLS, σ_t² = σ_a² + (κ(‖a_t‖ - 1))² + (k sd_t)²
    q_0 prior Λ^{1/2} Log(q_ref* q_0), Λ = n nᵀ/σ_h² + (I - n nᵀ)/σ_tilt², n = R_ref^T e_z (heading axis)
    bias      b/σ_b (constant), or b_0/σ_b and (b_{t+1} - b_t)/(σ_rw √Δt_t) (random walk)
    rest      (ω_t - b_t)/σ_ω on detected standstill samples (zero-rate pseudo-measurement)

With cost="original" every weight is 1, the accelerometer is used raw, q_0 = identity is held fixed and
there is no bias: the objective is exactly :func:`orientrack.trajectory.cost.original_cost`.

The weights, priors and the start come from :func:`orientrack.trajectory.problem.build_problem`; this module
evaluates, linearises and steps.

Speed. Everything per sample is written out component-wise on component-major arrays ((4, T) quaternions, (3, T)
vectors, (3, 3, T) blocks; :mod:`orientrack.trajectory.kernels`), so NumPy's inner loops run over T rather than over
axes of length 3 (several times slower), and the 3x3 algebra uses closed forms instead of batched matrix products.
The passes run over chunks of samples (``_CHUNK``) so that their temporaries stay in the CPU cache; small angles use
Taylor series instead of sin/cos/atan2; and long reductions use einsum, not BLAS (threaded BLAS on such thin
products costs more in thread overhead than it saves, badly so on a busy machine).
The Jacobians are those of :func:`orientrack.trajectory.cost.gyro_jacobians` and
:func:`orientrack.trajectory.cost.gravity_jacobian`; tests check the assembled system against central
differences of the cost.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import quat
from orientrack.so3 import right_jacobian_inv
from orientrack.trajectory import banded
from orientrack.trajectory.cost import _jr_coeffs, _jr_inv_coeff, robust_rho_weight
from orientrack.trajectory.kernels import cross, gravity_body, qconj_mul, qexp, qlog, qmul, rotmat
from orientrack.trajectory.options import SolverOptions
from orientrack.trajectory.problem import Problem

Array = NDArray[np.float64]

_MAX_DAMPING = 1e12
_DAMPING_UP = 10.0  # after a rejected step
_DAMPING_DOWN = 3.0  # after an accepted step (slower than up: fewer rejections on kinks)
_CHUNK = 8192  # samples per pass of evaluate / linearize / _retract: their temporaries stay in the CPU cache


# ---------------------------------------------------------------- residuals, cost, normal equations


@dataclass
class _Eval:
    cost: float
    phi: Array  # (3, T-1)
    e: Array  # (3, T-1)
    step: Array  # (4, T-1)
    r: Array  # (3, T)
    g_body: Array  # (3, T)
    irls: Array  # (T,)
    e_prior: Array | None  # (3,)


def _phi(p: Problem, b: Array | None) -> Array:
    rate = p.omega_c[:, :-1]
    if b is not None:
        rate = rate - (b[:, None] if b.ndim == 1 else b[:, :-1])
    phi = rate * p.dt
    if not p.gyro_valid.all():
        phi[:, ~p.gyro_valid] = 0.0
    return phi


def evaluate(p: Problem, q: Array, b: Array | None) -> _Eval:
    """Residuals and the robust cost at (q, b).

    Args:
        p: the problem.
        q: (4, T) component-major wxyz unit quaternions q_world_body.
        b: bias (3,) constant, (3, T) random walk, or None.
    """
    T = q.shape[1]
    phi = _phi(p, b)
    cache = p.step_cache if b is None else None
    cached = cache is not None
    step = cache if cache is not None else np.empty((4, T - 1))
    e = np.empty((3, T - 1))
    cost = 0.0
    # In chunks of samples, so that the temporaries stay in the CPU cache.
    for lo in range(0, T - 1, _CHUNK):
        hi = min(lo + _CHUNK, T - 1)
        if cached:
            st = step[:, lo:hi]
        else:
            st = step[:, lo:hi] = qexp(phi[:, lo:hi])
        ec = e[:, lo:hi] = qlog(qconj_mul(q[:, lo + 1 : hi + 1], qmul(q[:, lo:hi], st)))
        cost += 0.5 * float(np.einsum("n,in,in->", p.w_gyro[lo:hi], ec, ec))
    if b is None:
        p.step_cache = step
    g_body = np.empty((3, T))
    r = np.empty((3, T))
    irls = np.ones(T)
    for lo in range(0, T, _CHUNK):
        hi = min(lo + _CHUNK, T)
        g = g_body[:, lo:hi] = gravity_body(q[:, lo:hi])
        rc = r[:, lo:hi] = p.acc_c[:, lo:hi] - g
        r2 = np.einsum("in,in->n", rc, rc)
        if p.loss is None:
            cost += 0.5 * float(np.einsum("n,n->", p.w_acc[lo:hi], r2))
        else:
            rho, irls[lo:hi] = robust_rho_weight(np.sqrt(r2 * p.w_acc[lo:hi]), p.loss, p.loss_scale)
            cost += float(np.sum(rho))
    e_prior = None
    if p.q_ref is not None and p.prior_info is not None:
        e_prior = quat.to_rotvec(quat.multiply(quat.conjugate(p.q_ref), q[:, 0]))
        cost += 0.5 * float(e_prior @ p.prior_info @ e_prior)
    if b is not None:
        b0 = b if b.ndim == 1 else b[:, 0]
        cost += 0.5 * p.bias_info * float(b0 @ b0)
        if b.ndim == 2 and p.w_rw is not None:
            db = np.diff(b, axis=1)
            cost += 0.5 * float(np.einsum("n,in,in->", p.w_rw, db, db))
        if p.w_rest is not None:
            res = p.omega_c - (b[:, None] if b.ndim == 1 else b)
            cost += 0.5 * float(np.einsum("n,in,in->", p.w_rest, res, res))
    return _Eval(cost, phi, e, step, r, g_body, irls, e_prior)


def _rest_terms(p: Problem, b: Array) -> tuple[Array, Any]:
    """Gradient and (isotropic) Hessian of ½ Σ w_rest |ω_t - b|² with respect to the bias.

    Returns (3,) and a float for a constant bias, (3, T) and (T,) for a random walk; zeros without rest.
    """
    if p.w_rest is None:
        return (np.zeros(3), 0.0) if b.ndim == 1 else (np.zeros_like(b), np.zeros(b.shape[1]))
    if b.ndim == 1:
        return -np.einsum("in,n->i", p.omega_c - b[:, None], p.w_rest), float(np.sum(p.w_rest))
    return -(p.omega_c - b) * p.w_rest, p.w_rest


def _step_matrix(p: Problem, ev: _Eval, b: Array | None) -> Array:
    """Exp(φ_t) as (3, 3, T-1) matrices (cached when there is no bias state)."""
    if b is not None:
        return rotmat(ev.step)
    if p.rot_cache is None:
        p.rot_cache = rotmat(ev.step)
    return p.rot_cache


def _gradient_only(
    p: Problem, ev: _Eval, b: Array | None
) -> tuple[Array, Array, Array, Array | None, Array | None]:
    """The gradient part of :func:`linearize` (same formulas, no normal-matrix blocks; in chunks)."""
    T = ev.r.shape[1]
    grad = np.zeros((3, T))
    g_t = np.empty((3, T - 1))  # bias gradient per gyro residual
    R_all = None if b is not None else _step_matrix(p, ev, b)
    for lo in range(0, T - 1, _CHUNK):
        hi = min(lo + _CHUNK, T - 1)
        e = ev.e[:, lo:hi]
        R = R_all[:, :, lo:hi] if R_all is not None else rotmat(ev.step[:, lo:hi])
        w = p.w_gyro[lo:hi]
        grad[:, lo:hi] += w * np.einsum("ijn,jn->in", R, e)
        grad[:, lo + 1 : hi + 1] -= w * e
        if b is None:
            continue
        wdt = w * p.dt[lo:hi] * p.gyro_valid[lo:hi]
        phi = ev.phi[:, lo:hi]
        p2 = np.einsum("in,in->n", phi, phi)
        a_c, b_c = _jr_coeffs(np.sqrt(p2))
        # J_rᵀ e = (1 - b|φ|²) e + a φ × e + b φ (φ·e)   (J_rᵀ = I + aΦ + bΦ²)
        Jte = (1.0 - b_c * p2) * e + a_c * cross(phi, e) + b_c * phi * np.einsum("in,in->n", phi, e)
        g_t[:, lo:hi] = -wdt * Jte
    for lo in range(0, T, _CHUNK):
        hi = min(lo + _CHUNK, T)
        grad[:, lo:hi] += (p.w_acc[lo:hi] * ev.irls[lo:hi]) * cross(ev.g_body[:, lo:hi], ev.r[:, lo:hi])
    if ev.e_prior is not None and p.prior_info is not None:
        Jp = right_jacobian_inv(ev.e_prior)
        grad[:, 0] += Jp.T @ (p.prior_info @ ev.e_prior)
    if p.fix_q0:
        grad[:, 0] = 0.0
    empty = np.zeros((0, 0, 0))
    if b is None:
        return empty, empty, grad, None, None
    g_rest, _ = _rest_terms(p, b)
    if b.ndim == 1:
        g_b = g_t.sum(axis=-1) + p.bias_info * b + g_rest
        return empty, empty, grad, empty, np.vstack([np.zeros((3, 3)), g_b])
    g6 = np.zeros((6, T))
    g6[:3] = grad
    g6[3:, :-1] = g_t
    assert p.w_rw is not None
    db = np.diff(b, axis=1) * p.w_rw
    g6[3:, :-1] -= db
    g6[3:, 1:] += db
    g6[3:, 0] += p.bias_info * b[:, 0]
    g6[3:] += g_rest
    return empty, empty, g6, None, None


def _gyro_chunk(
    p: Problem,
    ev: _Eval,
    b: Array | None,
    lo: int,
    hi: int,
    R: Array,
    A: Array,
    B: Array,
    grad: Array,
    C: Array | None = None,
) -> tuple[Any, ...] | None:
    """Gyro residuals lo..hi-1 into A (both sides), B, grad (in place); with a bias, returns their bias pieces
    (C_a, C_b, J_rᵀe, φ, d_jj, d_pp, d_ii, g_t) for :func:`linearize` to place. Given the (3, 3, T) border C
    of a constant bias, C_a and C_b are added into it directly (C[:, :, lo:hi] and C[:, :, lo+1:hi+1]) and
    returned as None."""
    e = ev.e[:, lo:hi]
    theta2 = np.einsum("in,in->n", e, e)
    c = _jr_inv_coeff(np.sqrt(theta2))
    ct2 = c * theta2
    kappa = 2.0 * c - 0.25 - c * ct2
    iso = 1.0 - kappa * theta2
    alpha = 1.0 - ct2
    beta = kappa + 0.5  # 2c + 1/4 - c²θ²
    Re = np.einsum("ijn,jn->in", R, e)
    w = p.w_gyro[lo:hi]
    wi, wk = w * iso, w * kappa
    bw = w * (1.0 - beta * theta2)
    aw = w * alpha
    betaw = w * beta
    wkRe, wke, bRe = wk * Re, wk * e, betaw * Re
    Aa, Ab = A[:, :, lo:hi], A[:, :, lo + 1 : hi + 1]
    for i in range(3):
        for j in range(i, 3):
            Aa[i, j] += wkRe[i] * Re[j]
            Ab[i, j] += wke[i] * e[j]
        Aa[i, i] += wi
        Ab[i, i] += wi
    e0, e1, e2 = e
    for i in range(3):
        Ri0, Ri1, Ri2 = R[i]
        # J_aᵀ J_b = -R_E (Mᵀ)² = -[(1 - βθ²) R_E - α R_E E + β (R_E e) eᵀ]; row i of R_E E is R_E[i, :] × e.
        B[i, 0, lo:hi] = aw * (Ri1 * e2 - Ri2 * e1) - bw * Ri0 - bRe[i] * e0
        B[i, 1, lo:hi] = aw * (Ri2 * e0 - Ri0 * e2) - bw * Ri1 - bRe[i] * e1
        B[i, 2, lo:hi] = aw * (Ri0 * e1 - Ri1 * e0) - bw * Ri2 - bRe[i] * e2
    grad[:, lo:hi] += w * Re
    grad[:, lo + 1 : hi + 1] -= w * e
    if b is None:
        return None

    # ∂e/∂b = -M J_r(φ) Δt on valid gyro samples (dropout residuals do not see the bias).
    dt = p.dt[lo:hi]
    wdt = w * dt * p.gyro_valid[lo:hi]
    phi = ev.phi[:, lo:hi]
    p2 = np.einsum("in,in->n", phi, phi)
    a_c, b_c = _jr_coeffs(np.sqrt(p2))
    n = hi - lo
    Jr = np.empty((3, 3, n))
    for i in range(3):
        bp = b_c * phi[i]
        for j in range(3):
            Jr[i, j] = bp * phi[j]
    diag = 1.0 - b_c * p2
    for i in range(3):
        Jr[i, i] += diag
    a0, a1, a2 = a_c * phi[0], a_c * phi[1], a_c * phi[2]
    Jr[0, 1] += a2
    Jr[1, 0] -= a2
    Jr[0, 2] -= a1
    Jr[2, 0] += a1
    Jr[1, 2] += a0
    Jr[2, 1] -= a0
    Jte = np.einsum("kjn,kn->jn", Jr, e)  # J_rᵀ e
    # Border blocks, row by row on (n,) arrays:
    # J_aᵀ W J_β = -W Δt R_E (MᵀM) J_r = -W Δt [(1 - κθ²) R_E J_r + κ (R_E e)(J_rᵀe)ᵀ]   (δ_t with b)
    # J_bᵀ W J_β = W Δt M² J_r = W Δt [(1 - βθ²) J_r + α E J_r + β e (J_rᵀe)ᵀ]          (δ_{t+1} with b)
    # with R_E = Exp(φ): R_E J_r(φ) = J_l(φ) = J_r(φ)ᵀ (no 3x3 product needed).
    # Added straight into the border when given, otherwise into zeros (x + 0 = x exactly).
    C_a = C[:, :, lo:hi] if C is not None else np.zeros((3, 3, n))
    C_b = C[:, :, lo + 1 : hi + 1] if C is not None else np.zeros((3, 3, n))
    wi_b = -wdt * iso
    w1_b, wa_b, wb_b = wdt * (1.0 - beta * theta2), wdt * alpha, wdt * beta
    kRe, bE = (-wdt * kappa) * Re, wb_b * e
    for j in range(3):
        J0, J1, J2 = Jr[0, j], Jr[1, j], Jr[2, j]
        ej = (e1 * J2 - e2 * J1, e2 * J0 - e0 * J2, e0 * J1 - e1 * J0)
        Jtej = Jte[j]
        for i in range(3):
            C_a[i, j] += wi_b * Jr[j, i] + kRe[i] * Jtej
            C_b[i, j] += w1_b * Jr[i, j] + wa_b * ej[i] + bE[i] * Jtej
    # J_βᵀ W J_β = W Δt² J_rᵀ (MᵀM) J_r = W Δt² [(1 - κθ²)(I + γΦ²) + κ (J_rᵀe)(J_rᵀe)ᵀ],
    # J_rᵀJ_r = I + γ Φ², γ = 2b - a² - b²|φ|², Φ² = φφᵀ - |φ|² I.
    gamma = 2.0 * b_c - a_c * a_c - b_c * b_c * p2
    wdt2 = wdt * dt
    d_jj = wdt2 * kappa
    d_pp = wdt2 * iso * gamma
    d_ii = wdt2 * iso * (1.0 - gamma * p2)
    g_t = -wdt * Jte
    if C is not None:
        return None, None, Jte, phi, d_jj, d_pp, d_ii, g_t
    return C_a, C_b, Jte, phi, d_jj, d_pp, d_ii, g_t


def _gravity_chunk(p: Problem, ev: _Eval, lo: int, hi: int, A: Array, grad: Array) -> None:
    """Gravity residuals of samples lo..hi-1 into A (upper triangle) and grad, in place.

    J = -hat(g), JᵀJ = |g|²I - ggᵀ, Jᵀr = g × r (IRLS weights applied)."""
    g = ev.g_body[:, lo:hi]
    r = ev.r[:, lo:hi]
    wa = p.w_acc[lo:hi] * ev.irls[lo:hi]
    wag = wa * g
    Ag = A[:, :, lo:hi]
    g0, g1, g2 = g
    wg0, wg1, wg2 = wag
    Ag[0, 0] += wg1 * g1 + wg2 * g2
    Ag[1, 1] += wg0 * g0 + wg2 * g2
    Ag[2, 2] += wg0 * g0 + wg1 * g1
    Ag[0, 1] -= wg0 * g1
    Ag[0, 2] -= wg0 * g2
    Ag[1, 2] -= wg1 * g2
    r0, r1, r2 = r
    grad[0, lo:hi] += wg1 * r2 - wg2 * r1
    grad[1, lo:hi] += wg2 * r0 - wg0 * r2
    grad[2, lo:hi] += wg0 * r1 - wg1 * r0


def linearize(
    p: Problem, ev: _Eval, b: Array | None, hessian: bool = True
) -> tuple[Array, Array, Array, Array | None, Array | None]:
    """Normal equations H δ = -g in component-major block form (weights and IRLS weights applied).

    Gyro blocks in closed form, from M = J_r^{-1}(e) = I + E/2 + cE², E = hat(e), θ = |e|, with
    J_a = M R_Eᵀ and J_b = -Mᵀ (:func:`orientrack.trajectory.cost.gyro_jacobians`):
    Me = Mᵀe = e;  MᵀM = MMᵀ = (1 - κθ²) I + κ eeᵀ, κ = 2c - 1/4 - c²θ²;
    (M^{±T})² = I ∓ αE + βE², α = 1 - cθ², β = 2c + 1/4 - c²θ².  Gravity: J = -hat(g), JᵀJ = |g|²I - ggᵀ.

    Computed in chunks of samples (:func:`_gyro_chunk`, :func:`_gravity_chunk`) so that the many (n,)
    temporaries stay in the CPU cache; with a random-walk bias in one chunk.

    Args:
        p, ev, b: the problem, its residuals at the current point, the current bias.
        hessian: False computes only the gradient (the blocks are returned as empty arrays, D as zeros).
    Returns:
        diag (m, m, T), upper (m, m, T-1), grad (m, T) [m = 3, or 6 with a random-walk bias], and for a
        constant bias the border C (3, 3, T) (C[i, j, t] couples δ_t[i] with b[j]) and [D; g_b] (4, 3);
        otherwise None, None.
    """
    if not hessian:
        return _gradient_only(p, ev, b)
    T = ev.r.shape[1]
    A = np.zeros((3, 3, T))
    B = np.empty((3, 3, T - 1))
    grad = np.zeros((3, T))
    R_all = None if b is not None else _step_matrix(p, ev, b)
    constant = b is not None and b.ndim == 1
    C = np.zeros((3, 3, T)) if constant else None
    D = np.zeros((3, 3))
    g_b = np.zeros(3)
    chunk = _CHUNK if b is None or constant else T
    parts: tuple[Array, ...] | None = None
    for lo in range(0, T - 1, chunk):
        hi = min(lo + chunk, T - 1)
        R = R_all[:, :, lo:hi] if R_all is not None else rotmat(ev.step[:, lo:hi])
        parts = _gyro_chunk(p, ev, b, lo, hi, R, A, B, grad, C)
        if C is not None and parts is not None:
            _, _, Jte, phi, d_jj, d_pp, d_ii, g_t = parts
            D += np.einsum("in,jn->ij", Jte * d_jj, Jte) + np.einsum("in,jn->ij", phi * d_pp, phi)
            D[np.diag_indices(3)] += float(np.sum(d_ii))
            g_b += g_t.sum(axis=-1)
    for lo in range(0, T, _CHUNK):
        _gravity_chunk(p, ev, lo, min(lo + _CHUNK, T), A, grad)
    for i in range(3):
        for j in range(i + 1, 3):
            A[j, i] = A[i, j]
    if ev.e_prior is not None and p.prior_info is not None:
        Jp = right_jacobian_inv(ev.e_prior)
        A[:, :, 0] += Jp.T @ p.prior_info @ Jp
        grad[:, 0] += Jp.T @ (p.prior_info @ ev.e_prior)
    if p.fix_q0:
        A[:, :, 0] = np.eye(3)
        B[:, :, 0] = 0.0
        grad[:, 0] = 0.0
    if b is None:
        return A, B, grad, None, None
    eye = np.eye(3)
    if constant:
        g_rest, h_rest = _rest_terms(p, b)
        D += (p.bias_info + h_rest) * eye
        g_b += p.bias_info * b + g_rest
        return A, B, grad, C, np.vstack([D, g_b])
    assert parts is not None
    C_a, C_b, Jte, phi, d_jj, d_pp, d_ii, g_t = parts
    # Random walk: per-sample 6x6 blocks [δ_t, b_t].
    assert p.w_rw is not None
    A6 = np.zeros((6, 6, T))
    U6 = np.zeros((6, 6, T - 1))
    g6 = np.zeros((6, T))
    A6[:3, :3] = A
    U6[:3, :3] = B
    g6[:3] = grad
    A6[:3, 3:, :-1] = C_a
    A6[3:, :3, :-1] = C_a.transpose(1, 0, 2)
    for i in range(3):
        for j in range(3):
            A6[3 + i, 3 + j, :-1] = d_jj * Jte[i] * Jte[j] + d_pp * phi[i] * phi[j]
        A6[3 + i, 3 + i, :-1] += d_ii
    U6[3:, :3] = C_b.transpose(1, 0, 2)
    g6[3:, :-1] = g_t
    db = np.diff(b, axis=1) * p.w_rw
    g6[3:, :-1] -= db
    g6[3:, 1:] += db
    for i in range(3, 6):
        A6[i, i, :-1] += p.w_rw
        A6[i, i, 1:] += p.w_rw
        U6[i, i] = -p.w_rw
        A6[i, i, 0] += p.bias_info
    g6[3:, 0] += p.bias_info * b[:, 0]
    g_rest, h_rest = _rest_terms(p, b)
    g6[3:] += g_rest
    for i in range(3, 6):
        A6[i, i] += h_rest
    return A6, U6, g6, None, None


def _solve_step(
    A: Array,
    U: Array,
    grad: Array,
    border: Array | None,
    Dg: Array | None,
    damping: float,
    order: NDArray[np.intp] | None = None,
    bandwidth: int | None = None,
) -> tuple[Array, Array | None]:
    """LM step (H + λ diag H) δ = -g, optionally with the per-sample states permuted in the band.

    Args:
        A, U: (M, M, T) diagonal and upper blocks; grad: (M, T); border: (M, k, T) coupling to k border states
            (bias, scale) or None, with Dg: (k + 1, k) their block and gradient (last row).
        damping: λ.
        order, bandwidth: component order and band width for :func:`banded.to_band` (default: as given, full
            block band). The permutation is applied while the band, the right-hand side and the border are
            written (no permuted copies of the blocks).
    Returns:
        δ as (M, T) in the blocks' order, and the border states' step (k,) or None.
    """
    M, T = grad.shape
    ab = banded.to_band(A, U, diag_scale=1.0 + damping, bandwidth=bandwidth, order=order)
    g = grad if order is None else grad[order]
    if border is None:
        dx, dy = banded.solve_band(ab, -g.T.ravel(), overwrite_rhs=True), None
    else:
        assert Dg is not None
        k = border.shape[1]
        D = Dg[:k] + damping * np.diag(np.diag(Dg[:k]))
        packed = np.empty((T * M, k + 1), order="F")  # [rhs, border], each written once
        np.negative(g.T, out=packed[:, 0].reshape(T, M))
        columns = packed[:, 1:].T.reshape(k, T, M)  # columns[j, t, i] = border row M t + i, column j
        for i, src in enumerate(range(M) if order is None else order):
            columns[:, :, i] = border[src]
        dx, dy = banded.solve_bordered(ab, packed, D, -Dg[k])
    step = dx.reshape(T, M).T
    return np.ascontiguousarray(step if order is None else step[np.argsort(order)]), dy


def _predicted_decrease(
    A: Array, grad: Array, Dg: Array | None, dx: Array, db: Array | None, damping: float
) -> float:
    """Decrease of the Gauss-Newton model by the LM step: -gᵀδ - ½ δᵀHδ.

    With (H + λ diag H) δ = -g this is ½ (-gᵀδ + λ δᵀ diag(H) δ), no product with H needed.

    Args:
        A: (m, m, T) diagonal blocks of H; grad: (m, T); Dg: (k + 1, k) border states' block [D; g_b] or
        None (k = 3 for the bias; any k, e.g. the specific-force model's bias and scale); dx: (m, T);
        db: (k,) or None.
    """
    m = grad.shape[0]
    g_dx = float(np.sum(grad * dx))
    d_dx = float(sum(np.dot(A[k, k] * dx[k], dx[k]) for k in range(m)))
    if Dg is not None and db is not None:
        k = Dg.shape[0] - 1
        g_dx += float(np.dot(Dg[k], db))
        d_dx += float(np.dot(np.diag(Dg[:k]) * db, db))
    return 0.5 * (-g_dx + damping * d_dx)


def _gradient_norm(grad: Array, grad_border: Array | None) -> float:
    """2-norm of the gradient: the banded part (m, T) and the border states' part (k,) or None."""
    total = float(np.sum(grad * grad))
    if grad_border is not None:
        total += float(np.sum(grad_border**2))
    return float(np.sqrt(total))


def initial_bias_state(p: Problem, T: int) -> Array | None:
    """The bias state LM starts from: (3,) constant, (3, T) random walk, or None without a bias state."""
    if p.bias == "constant":
        return p.b_init.copy()
    if p.bias == "random_walk":
        return np.tile(p.b_init[:, None], (1, T))
    return None


def bias_output(b: Array | None) -> Array | None:
    """The bias as SolveResult reports it: (3,), (T, 3) or None, from the state layout (3,) / (3, T)."""
    return None if b is None else (b if b.ndim == 1 else np.ascontiguousarray(b.T))


def stop_message(decrease: float, old_cost: float, step_max: float, options: SolverOptions) -> str | None:
    """Why LM stops after an accepted step (relative decrease or step below tolerance), or None to go on."""
    if decrease <= options.tolerance * old_cost:
        return f"relative cost decrease {decrease / max(old_cost, 1e-300):.2g} below tolerance"
    if step_max <= options.step_tolerance:
        return f"step {step_max:.2g} rad below tolerance"
    return None


_PROJECTED_RATIO_MAX = 0.5  # the projected stop needs decreases that at least halve from step to step
_PROJECTED_DECREASE_MAX = 10.0  # ... and a last decrease within this factor of the tolerance


def projected_stop(decreases: list[float], cost: float, options: SolverOptions) -> str | None:
    """Stop after an accepted step when the decrease projected for the next step is below tolerance.

    Near the minimum LM converges at least linearly: successive cost decreases d_{k-1}, d_k shrink by a
    roughly constant factor r = d_k / d_{k-1} (or faster). The next step would then decrease the cost by
    about d_k r = d_k² / d_{k-1}; when that is below ``tolerance × cost`` the next iteration (a full
    linearisation and banded solve) would only confirm convergence through its predicted decrease, so it is
    skipped. Applies only when the last two ratios are both at most 0.5 (a steady contraction, not the
    zig-zag of an ill-conditioned valley) and d_k itself is within 10 x the tolerance, so that even when the
    projection is too optimistic the cost stays within about 10 x tolerance (relative) of where the other
    criteria would stop.

    Args:
        decreases: the cost decreases of the accepted steps so far, the last one just taken.
        cost: the cost after that step.
    Returns:
        The stop message, or None to go on.
    """
    if len(decreases) < 3:
        return None
    d2, d1, d0 = decreases[-3:]
    if not (0.0 <= d0 <= _PROJECTED_RATIO_MAX * d1 and d1 <= _PROJECTED_RATIO_MAX * d2):
        return None
    limit = options.tolerance * cost
    projected = d0 * d0 / d1
    if d0 <= _PROJECTED_DECREASE_MAX * limit and projected <= limit:
        return f"projected relative decrease {projected / max(cost, 1e-300):.2g} below tolerance"
    return None


def _retract(q: Array, b: Array | None, dx: Array, db: Array | None) -> tuple[Array, Array | None]:
    q_new = np.empty_like(q)
    for lo in range(0, q.shape[1], _CHUNK):
        hi = min(lo + _CHUNK, q.shape[1])
        qc = qmul(q[:, lo:hi], qexp(dx[:3, lo:hi]))
        qc /= np.sqrt(np.einsum("in,in->n", qc, qc))
        q_new[:, lo:hi] = qc
    if dx.shape[0] == 6:
        assert b is not None
        return q_new, b + dx[3:]
    if b is None:
        return q_new, None
    assert db is not None
    return q_new, b + db


def orientation_covariance(A: Array, U: Array, border: Array | None, corner: Array | None) -> Array:
    """Each sample's orientation covariance under the Gauss-Newton approximation at the solution: the 3 x 3
    orientation part of the diagonal blocks of H⁻¹ (H undamped, the robust loss's IRLS weights in it; the other
    per-sample and border states marginalised), in the right perturbation's body axes, rad².

    Args:
        A, U: (M, M, T) diagonal and (M, M, T-1) upper blocks of H, the orientation first in each block.
        border, corner: (M, k, T) and (k, k), the border states' coupling and block, or None.
    Returns:
        (T, 3, 3).
    """
    return np.ascontiguousarray(banded.inverse_diagonal_blocks(A, U, border, corner)[:, :3, :3])


def levenberg_marquardt(
    p: Problem,
    q_init: Array,
    options: SolverOptions,
    progress: Callable[[int, int, float], None] | None = None,
) -> dict[str, Any]:
    """Run LM from q_init ((T, 4) wxyz). Returns a dict of the SolveResult fields it determines.

    With a robust gravity loss the first step is a plain least-squares one (IRLS weights 1): from a
    starting tilt that is degrees off, the robust weights would discount most gravity residuals and the
    first steps would be short. It is kept only if it lowers the robust cost; otherwise the iteration goes
    on with the robust linearisation. Stopping: relative decrease, step or gradient below tolerance, the
    predicted decrease of the next step below tolerance, or the projected one (:func:`projected_stop`).
    """
    start = time.perf_counter()
    max_it = options.max_iterations if options.max_iterations is not None else 50
    T = q_init.shape[0]
    q = np.ascontiguousarray(q_init.T)
    b = initial_bias_state(p, T)
    ev = evaluate(p, q, b)
    history = [ev.cost]
    damping = options.initial_damping
    converged = False
    message = f"reached max_iterations={max_it}"
    it = 0
    plain = p.loss is not None  # the first linearisation uses IRLS weights 1
    lin = linearize(p, replace(ev, irls=np.ones_like(ev.irls)) if plain else ev, b)
    decreases: list[float] = []
    while it < max_it:
        A, U, grad, C, Dg = lin
        gmax = float(np.max(np.abs(grad)))
        if Dg is not None:
            gmax = max(gmax, float(np.max(np.abs(Dg[3]))))
        if gmax <= options.gradient_tolerance * (1.0 + ev.cost):
            if plain:  # the plain gradient is not the robust cost's: look at that one
                plain = False
                lin = linearize(p, ev, b)
                continue
            converged = True
            message = "gradient below tolerance"
            break
        if not plain:
            it += 1
        accepted = False
        while damping <= _MAX_DAMPING:
            try:
                dx, db = _solve_step(A, U, grad, C, Dg, damping)
            except np.linalg.LinAlgError:
                if plain:
                    break
                damping = max(damping * 10.0, 1e-6)
                continue
            predicted = _predicted_decrease(A, grad, Dg, dx, db, damping)
            if predicted <= options.tolerance * ev.cost:
                break
            q_new, b_new = _retract(q, b, dx, db)
            ev_new = evaluate(p, q_new, b_new)
            if np.isfinite(ev_new.cost) and ev_new.cost <= ev.cost:
                accepted = True
                break
            if plain:
                break
            damping *= _DAMPING_UP
        if plain:
            plain = False
            if not accepted:  # the plain step did not lower the robust cost: linearise the robust one
                lin = linearize(p, ev, b)
                continue
            it += 1
        if not accepted:
            converged = True
            history.append(ev.cost)
            if damping <= _MAX_DAMPING:
                # The step's model decrease is below tolerance: taking it cannot change the cost by more
                # than the relative-decrease criterion allows, so stop here and save its evaluation.
                message = (
                    f"predicted relative decrease {predicted / max(ev.cost, 1e-300):.2g} below tolerance"
                )
            else:
                message = "no decrease even with the largest damping (at a minimum up to rounding)"
            break
        decrease = ev.cost - ev_new.cost
        step_max = float(np.max(np.abs(dx)))
        if db is not None:
            step_max = max(step_max, float(np.max(np.abs(db))))
        old_cost = ev.cost
        q, b, ev = q_new, b_new, ev_new
        damping = max(damping / _DAMPING_DOWN, 1e-15)
        history.append(ev.cost)
        if progress is not None:
            progress(it, max_it, ev.cost)
        decreases.append(decrease)
        stop = stop_message(decrease, old_cost, step_max, options) or projected_stop(
            decreases, ev.cost, options
        )
        if stop is not None:
            converged, message = True, stop
        # Stopping needs only the gradient (for the report), not the normal matrix.
        lin = linearize(p, ev, b, hessian=not converged)
        if converged:
            break
    if plain:  # no iteration ran (max_iterations=0): report the robust cost's gradient, not the plain one
        lin = linearize(p, ev, b, hessian=False)
    gnorm = _gradient_norm(lin[2], None if lin[4] is None else lin[4][3])
    seconds = time.perf_counter() - start
    cov = None
    if options.covariance and options.cost == "full":
        A, U, _, C, Dg = linearize(p, ev, b)
        cov = orientation_covariance(A, U, C, None if Dg is None else Dg[:3])
    return {
        "orientation_cov": cov,
        "q_world_body": np.ascontiguousarray(q.T),
        "bias_rad_s": bias_output(b),
        "cost_history": np.asarray(history),
        "iterations": it,
        "gradient_norm": gnorm,
        "seconds": seconds,
        "converged": converged,
        "message": message,
    }
