"""The orientation cost: the original ECE276A objective on R^4, and manifold residuals with Jacobians.

Original cost (ECE276A PR1), with Δt_t = t_{t+1} - t_t, φ_t = ω_t Δt_t and q_0 fixed:

    c(q_1:T) = ½ Σ_{t=0}^{T-2} ‖2 log(q_{t+1}^{-1} ⊗ q_t ⊗ exp([0, φ_t/2]))‖²
             + ½ Σ_{t=1}^{T-1} ‖[0, a_t] - h(q_t)‖²,
    h(q) = q^{-1} ⊗ [0, 0, 0, 1] ⊗ q.

It is evaluated for any nonzero q in R^4 with q^{-1} = q*/‖q‖² and the quaternion logarithm
log r = [ln‖r‖, arccos(r_w/‖r‖) r_v/‖r_v‖], so that its R^4 gradient (needed by projected gradient descent) is
well defined. One deliberate difference from a literal implementation: the residual quaternion is taken with
the sign that makes r_w >= 0, so q and -q give the same cost (a literal log would count 2π - α for a residual
of angle α whose quaternion has r_w < 0). For sign-continuous trajectories with residual angles below π, i.e.
every trajectory the solvers produce, the two are identical.

Manifold residuals (for Gauss-Newton) use right perturbations q ⊕ δ = q ⊗ exp(δ), δ a body-frame rotation
vector (:mod:`orientrack.conventions`):

    gyro:    e_t = Log(q_{t+1}* ⊗ q_t ⊗ Exp(φ_t)),  φ_t = (ω_t - b) Δt_t
    gravity: r_t = a_t - R_t^T e_z
"""

from __future__ import annotations

from typing import Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack import quat
from orientrack.errors import OrientrackError

Array = NDArray[np.float64]

_SMALL = 1e-8
_EZ = np.array([0.0, 0.0, 1.0])


def _check_inputs(q: ArrayLike, t_s: ArrayLike, omega: ArrayLike, acc: ArrayLike) -> tuple[Array, ...]:
    q = np.asarray(q, dtype=float)
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(omega, dtype=float)
    a = np.asarray(acc, dtype=float)
    n = t.shape[0] if t.ndim == 1 else -1
    if n < 2 or q.shape != (n, 4) or w.shape != (n, 3) or a.shape != (n, 3):
        raise OrientrackError(
            "expected q_world_body (T, 4), t_s (T,), omega_body_rad_s (T, 3), acc_body_g (T, 3) with T >= 2, "
            f"got {q.shape}, {t.shape}, {w.shape}, {a.shape}"
        )
    return q, t, w, a


def _theta_grad(r: Array) -> tuple[Array, Array]:
    """θ = 2 atan2(‖r_v‖, |r_w|) and the R^4 gradient of ½θ² (θ is scale invariant in r)."""
    rw = r[:, 0]
    rv = r[:, 1:]
    s = np.linalg.norm(rv, axis=-1)
    aw = np.abs(rw)
    n2 = rw * rw + s * s
    theta = 2.0 * np.arctan2(s, aw)
    small = s < _SMALL * np.maximum(aw, 1e-300)
    safe_s = np.where(small, 1.0, s)
    # θ/s → 2/|r_w| as s → 0 (Taylor: 2/|w| (1 - s²/(3w²))).
    theta_over_s = np.where(small, 2.0 / np.maximum(aw, 1e-300), theta / safe_s)
    sign = np.where(rw < 0.0, -1.0, 1.0)
    grad = np.empty_like(r)
    grad[:, 0] = -2.0 * sign * theta * s / n2
    grad[:, 1:] = (2.0 * aw * theta_over_s / n2)[:, None] * rv
    return theta, grad


@overload
def original_cost(
    q_world_body: ArrayLike,
    t_s: ArrayLike,
    omega_body_rad_s: ArrayLike,
    acc_body_g: ArrayLike,
    return_gradient: Literal[False] = False,
) -> float: ...


@overload
def original_cost(
    q_world_body: ArrayLike,
    t_s: ArrayLike,
    omega_body_rad_s: ArrayLike,
    acc_body_g: ArrayLike,
    return_gradient: Literal[True],
) -> tuple[float, Array]: ...


def original_cost(
    q_world_body: ArrayLike,
    t_s: ArrayLike,
    omega_body_rad_s: ArrayLike,
    acc_body_g: ArrayLike,
    return_gradient: bool = False,
) -> float | tuple[float, Array]:
    """The original ECE276A PR1 cost (module docstring) and, on request, its exact gradient in R^4.

    Args:
        q_world_body: (T, 4) wxyz quaternions, nonzero (unit for the cost to mean what it says); row 0 is the
            fixed start but its gradient row is returned too.
        t_s: (T,) sample times in s.
        omega_body_rad_s: (T, 3) body rates in rad/s (rows 0..T-2 are used).
        acc_body_g: (T, 3) specific force in g (rows 1..T-1 are used).
        return_gradient: also return ∂c/∂q.
    Returns:
        The cost, or (cost, (T, 4) gradient with respect to every q_t as a vector in R^4).
    """
    q, t, w, a = _check_inputs(q_world_body, t_s, omega_body_rad_s, acc_body_g)
    dt = np.diff(t)
    e = quat.from_rotvec(w[:-1] * dt[:, None])
    qa, qb = q[:-1], q[1:]
    s = quat.multiply(qa, e)
    r = quat.multiply(quat.conjugate(qb), s)
    theta, g_r = _theta_grad(r)
    na2 = np.sum(qa * qa, axis=-1)
    nb2 = np.sum(qb * qb, axis=-1)
    log_norm = 0.5 * (np.log(na2) - np.log(nb2))
    cost_gyro = 0.5 * np.sum(theta * theta) + 2.0 * np.sum(log_norm * log_norm)

    qc = q[1:]
    wq, xq, yq, zq = qc.T
    n2 = np.sum(qc * qc, axis=-1)
    p = np.stack(
        [2 * (xq * zq - wq * yq), 2 * (yq * zq + wq * xq), wq * wq - xq * xq - yq * yq + zq * zq], -1
    )
    h = p / n2[:, None]
    res = a[1:] - h
    cost_acc = 0.5 * np.sum(res * res)
    cost = float(cost_gyro + cost_acc)
    if not return_gradient:
        return cost

    grad = np.zeros_like(q)
    # ½θ²(r') with r' = qb* ⊗ qa ⊗ e (bilinear); L(a)^T = L(a*) and R(b)^T = R(b*) give the pullbacks.
    grad[:-1] += quat.multiply(quat.multiply(qb, g_r), quat.conjugate(e))
    grad[1:] += quat.multiply(s, quat.conjugate(g_r))
    grad[:-1] += (4.0 * log_norm / na2)[:, None] * qa
    grad[1:] -= (4.0 * log_norm / nb2)[:, None] * qb
    # Gravity term: h = p(q)/‖q‖², ∂c/∂q = -(a - h)^T ∂h/∂q.
    dp = np.stack(
        [
            np.stack([-2 * yq, 2 * zq, -2 * wq, 2 * xq], -1),
            np.stack([2 * xq, 2 * wq, 2 * zq, 2 * yq], -1),
            np.stack([2 * wq, -2 * xq, -2 * yq, 2 * zq], -1),
        ],
        axis=-2,
    )
    dh = dp / n2[:, None, None] - (2.0 / (n2 * n2))[:, None, None] * p[:, :, None] * qc[:, None, :]
    grad[1:] -= np.einsum("ni,nij->nj", res, dh)
    return cost, grad


def tangent_gradient(q_world_body: ArrayLike, grad_r4: ArrayLike) -> Array:
    """Map an R^4 gradient at unit quaternions to the right-perturbation gradient ∂c/∂δ.

    q ⊗ exp(δ) ≈ q + ½ q ⊗ [0, δ], so ∂c/∂δ = ½ vec(q* ⊗ ∇_q c).

    Args:
        q_world_body: (T, 4) wxyz unit quaternions.
        grad_r4: (T, 4) gradient in R^4.
    Returns:
        (T, 3) gradient with respect to body-frame rotation vectors.
    """
    return 0.5 * quat.multiply(quat.conjugate(q_world_body), grad_r4)[..., 1:]


def _hat(v: Array) -> Array:
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


_SERIES_BELOW = 0.3  # rad; below, the coefficients below come from their Taylor series (error < 1e-14)


def _jr_inv_coeff(theta: Array) -> Array:
    """c(θ) = 1/θ² - (1 + cos θ)/(2θ sin θ) of J_r^{-1} = I + E/2 + cE² (series for small θ: no cancellation)."""
    t2 = theta * theta
    out = 1.0 / 12.0 + t2 * (1.0 / 720.0 + t2 * (1.0 / 30240.0 + t2 * (1.0 / 1209600.0 + t2 / 47900160.0)))
    big = theta >= _SERIES_BELOW
    if np.any(big):
        t = theta[big]
        out[big] = 1.0 / t**2 - (1.0 + np.cos(t)) / (2.0 * t * np.sin(t))
    return out


def _jr_coeffs(theta: Array) -> tuple[Array, Array]:
    """a(θ) = (1 - cos θ)/θ², b(θ) = (θ - sin θ)/θ³ of J_r (series for small θ: no cancellation)."""
    t2 = theta * theta
    a = 0.5 - t2 * (1.0 / 24.0 - t2 * (1.0 / 720.0 - t2 * (1.0 / 40320.0 - t2 / 3628800.0)))
    b = 1.0 / 6.0 - t2 * (1.0 / 120.0 - t2 * (1.0 / 5040.0 - t2 * (1.0 / 362880.0 - t2 / 39916800.0)))
    big = theta >= _SERIES_BELOW
    if np.any(big):
        t = theta[big]
        a[big] = (1.0 - np.cos(t)) / t**2
        b[big] = (t - np.sin(t)) / t**3
    return a, b


def gyro_residuals(q_world_body: Array, phi_rad: Array) -> tuple[Array, Array]:
    """Gyro residuals e_t = Log(q_{t+1}* ⊗ q_t ⊗ Exp(φ_t)).

    Args:
        q_world_body: (T, 4) wxyz unit quaternions.
        phi_rad: (T-1, 3) body-frame rotation increments φ_t = (ω_t - b) Δt_t in rad.
    Returns:
        e: (T-1, 3) residual rotation vectors in rad; step: (T-1, 4) Exp(φ_t).
    """
    step = quat.from_rotvec(phi_rad)
    d = quat.multiply(quat.conjugate(q_world_body[1:]), quat.multiply(q_world_body[:-1], step))
    return quat.to_rotvec(d), step


def gyro_jacobians(e: Array, step: Array, phi_rad: Array | None = None) -> tuple[Array, Array, Array | None]:
    """Jacobians of :func:`gyro_residuals` with respect to right perturbations and to φ.

    q_t → q_t Exp(δ_t): ∂e/∂δ_t = J_r^{-1}(e) Exp(φ_t)^T;  ∂e/∂δ_{t+1} = -J_l^{-1}(e);
    φ_t → φ_t + ε: ∂e/∂ε = J_r^{-1}(e) J_r(φ_t) (so ∂e/∂b = -J_r^{-1}(e) J_r(φ_t) Δt_t).

    Args:
        e: (N, 3) residuals; step: (N, 4) Exp(φ_t); phi_rad: (N, 3) φ_t, or None to skip ∂e/∂φ.
    Returns:
        (N, 3, 3) ∂e/∂δ_t, (N, 3, 3) ∂e/∂δ_{t+1}, (N, 3, 3) ∂e/∂φ_t or None.
    """
    theta = np.linalg.norm(e, axis=-1)
    c = _jr_inv_coeff(theta)[:, None, None]
    E = _hat(e)
    E2 = E @ E
    eye = np.eye(3)
    jr_inv = eye + 0.5 * E + c * E2
    jl_inv = eye - 0.5 * E + c * E2
    R_step = quat.to_matrix(step)
    J_a = jr_inv @ np.swapaxes(R_step, -1, -2)
    J_b = -jl_inv
    J_phi = None
    if phi_rad is not None:
        a, b = _jr_coeffs(np.linalg.norm(phi_rad, axis=-1))
        P = _hat(phi_rad)
        jr = eye - a[:, None, None] * P + b[:, None, None] * (P @ P)
        J_phi = jr_inv @ jr
    return J_a, J_b, J_phi


def gravity_residuals(q_world_body: Array, acc_body_g: Array) -> tuple[Array, Array]:
    """Gravity residuals r_t = a_t - R_t^T e_z (specific force in g, body frame).

    Args:
        q_world_body: (N, 4) wxyz unit quaternions.
        acc_body_g: (N, 3) measured specific force in g (possibly normalised).
    Returns:
        r: (N, 3) residuals in g; g_body: (N, 3) predicted R_t^T e_z.
    """
    w, x, y, z = q_world_body.T
    g_body = np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)
    return acc_body_g - g_body, g_body


def gravity_jacobian(g_body: Array) -> Array:
    """∂r_t/∂δ_t = -hat(R_t^T e_z), since (R Exp(δ))^T e_z ≈ R^T e_z + hat(R^T e_z) δ.

    Args:
        g_body: (N, 3) predicted R_t^T e_z.
    Returns:
        (N, 3, 3).
    """
    return -_hat(g_body)


def robust_rho_weight(s: Array, loss: str | None, scale: float) -> tuple[Array, Array]:
    """Robust loss ρ(s) of a whitened residual norm s and its IRLS weight ρ'(s)/s.

    ρ is normalised so that ρ(s) ≈ ½ s² for small s: Huber ρ = ½s² (s ≤ k), k s - ½k² (s > k);
    Cauchy ρ = ½k² log(1 + s²/k²).

    Args:
        s: (N,) non-negative whitened residual norms.
        loss: "huber", "cauchy" or None (plain least squares).
        scale: the threshold k in whitened units.
    Returns:
        (N,) ρ(s) and (N,) IRLS weights in (0, 1].
    """
    if loss is None:
        return 0.5 * s * s, np.ones_like(s)
    k = float(scale)
    if loss == "huber":
        inlier = s <= k
        rho = np.where(inlier, 0.5 * s * s, k * s - 0.5 * k * k)
        weight = np.where(inlier, 1.0, k / np.maximum(s, 1e-300))
        return rho, weight
    if loss == "cauchy":
        u = s * s / (k * k)
        return 0.5 * k * k * np.log1p(u), 1.0 / (1.0 + u)
    raise OrientrackError(f"expected robust_loss 'huber', 'cauchy' or None, got {loss!r}")


def gravity_direction_to_quat(acc_body_g: ArrayLike) -> Array:
    """The tilt-only orientation whose gravity direction matches a measured specific force.

    Returns the smallest rotation q_world_body with R^T e_z ∥ a (heading left at zero in that sense).

    Args:
        acc_body_g: (3,) specific force in g.
    Returns:
        (4,) wxyz unit quaternion.
    """
    a = np.asarray(acc_body_g, dtype=float)
    n = np.linalg.norm(a)
    if not np.isfinite(n) or n == 0.0:
        return quat.identity()
    a = a / n
    # R maps body a to world e_z: q = normalize([1 + a·e_z, a × e_z]) (half-way quaternion).
    v = np.cross(a, _EZ)
    w = 1.0 + a[2]
    if w < 1e-9:
        return np.array([0.0, 1.0, 0.0, 0.0])
    return quat.normalize(np.concatenate([[w], v]))
