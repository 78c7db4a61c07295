"""Specific-force model: a world-velocity state that makes the accelerometer's linear acceleration explicit.

The per-sample gravity residual of :mod:`orientrack.trajectory.gauss_newton` treats every accelerometer
sample as an independent measurement of gravity, although linear acceleration (hand motion, a swinging rig)
is strongly correlated in time. Here each sample's specific force drives a world velocity v_t (in g·s):

    velocity  r_t = (v_{t+1} - v_t) - u_t Δt_t,  u_t = R_t a_t - g e_z,  weight 1/(σ_f Δt_t)²   (σ_f in g)
    v prior   v_t,                                              weight Δt_t / σ_v²      (σ_v in g·s, per √s)

with a_t the raw specific force (g), g the median |a_t| at rest (so an accelerometer scale error does not
drive a vertical drift) and the prior a continuous-time ∫ |v|²/σ_v² dt / (1 s): a hand-held or rig-mounted
body does not fly away. A tilt error θ then shows up as a constant horizontal acceleration g θ whose
integral the prior does not allow, while zero-mean linear accelerations integrate to a small velocity: only
the low-frequency part of the accelerometer informs tilt, as in a forward-backward low-pass filter, but
exact and inside the least squares. The per-sample gravity residual is kept, scaled by
``SolverOptions.inertial_gravity_scale`` (0 drops it).

The state per sample becomes [δ_t, (b_t,) v_t] (m = 6, or 9 with a random-walk bias), still block
tridiagonal, with the constant bias as the same dense border; every other residual and its Jacobian is
that of :func:`orientrack.trajectory.gauss_newton.linearize`. Jacobian of the velocity residual with
respect to the right perturbation q_t Exp(δ_t): R_t Exp(δ) a ≈ R_t (a + δ × a), so ∂r_t/∂δ_t = Δt R_t hat(a_t),
∂r_t/∂v_t = -I, ∂r_t/∂v_{t+1} = I. With ``inertial_acc_timing="trapezoid"`` the step integrates
½ (u_t + u_{t+1}) instead of u_t (timing-neutral: the accelerometer sample is not assigned to either end of the
interval), and r_t also depends on δ_{t+1} (½ Δt R_{t+1} hat(a_{t+1})); still block tridiagonal. With
"backward" the step integrates R_t a_{t+1}: the sample at t+1 describes the interval ending at it, as for
``gyro_timing="backward"`` (BROAD).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import quat
from orientrack.errors import OrientrackError
from orientrack.trajectory import banded, kernels, problem
from orientrack.trajectory import gauss_newton as gn
from orientrack.trajectory.cost import gyro_jacobians
from orientrack.trajectory.options import SolverOptions

Array = NDArray[np.float64]

G_M_S2 = 9.80665  # velocity is carried in g·s internally; σ_v is given in m/s


@dataclass
class InertialTerm:
    """Data of the velocity residuals (component-major).

    Attributes:
        acc: (3, T) raw specific force in g (zero where invalid).
        dt: (T-1,) sample intervals, s.
        w_vel: (T-1,) 1/(σ_f Δt)² on steps whose start sample has a valid accelerometer reading, else 0.
        w_prior: (T,) Δt/σ_v² (σ_v in g·s).
        g_mag: gravity magnitude in g used for the prediction (median |a| at rest, else 1).
        w_kin: (T-1,) 1/(σ_k² Δt) of the position residual p_{t+1} - p_t - v_t Δt, or None without a
            position state.
        w_pos: (T,) Δt/σ_p² of the zero-mean position prior (σ_p in g·s²), or None.
        acc_weight_next: c; the step t integrates (1 - c) u_t + c u_{t+1} (0: forward, ½: trapezoid).
    """

    acc: Array
    dt: Array
    w_vel: Array
    w_prior: Array
    g_mag: float
    w_kin: Array | None = None
    w_pos: Array | None = None
    acc_weight_next: float = 0.0


def build_term(
    t_s: Array, acc_body_g: Array, options: SolverOptions, rest: NDArray[np.bool_] | None = None
) -> InertialTerm:
    """The velocity residual data of one recording.

    Args:
        t_s: (T,) sample times, s.
        acc_body_g: (T, 3) calibrated specific force, g (non-finite rows are skipped).
        options: uses ``velocity_prior_m_s`` (must be set), ``position_prior_m`` and ``inertial_acc_noise_g``.
        rest: (T,) standstill samples: g is their median |a| (1 g with fewer than 20), so an accelerometer
            scale error does not drive a vertical velocity; the median over moving samples would be biased
            upward by the linear acceleration.
    Returns:
        :class:`InertialTerm`.
    """
    if options.velocity_prior_m_s is None:
        raise OrientrackError("expected SolverOptions.velocity_prior_m_s > 0 for the specific-force model")
    dt = np.diff(t_s)
    norm = np.linalg.norm(acc_body_g, axis=-1)
    ok = np.isfinite(norm) & (norm > 1e-6)
    acc = np.where(ok[:, None], acc_body_g, 0.0)
    still = ok if rest is None else ok & rest
    g_mag = float(np.median(norm[still])) if rest is not None and still.sum() >= 20 else 1.0
    if options.inertial_acc_timing == "backward":
        # The sample at t+1 describes the interval [t, t+1] (as gyro_timing="backward"): shift by one.
        acc = np.concatenate([acc[1:], acc[-1:]])
        ok = np.append(ok[1:], ok[-1])
    sigma_f = options.inertial_acc_noise_g
    w_vel = np.where(ok[:-1], 1.0 / (sigma_f * dt) ** 2, 0.0)
    sigma_v = options.velocity_prior_m_s / G_M_S2
    dt_full = np.append(dt, dt[-1])
    w_kin = w_pos = None
    if options.position_prior_m is not None:
        w_kin = 1.0 / ((options.velocity_prior_m_s / G_M_S2) ** 2 * dt)
        w_pos = dt_full / (options.position_prior_m / G_M_S2) ** 2
    return InertialTerm(
        acc=np.ascontiguousarray(acc.T),
        dt=dt,
        w_vel=w_vel,
        w_prior=dt_full / sigma_v**2,
        g_mag=g_mag,
        w_kin=w_kin,
        w_pos=w_pos,
        acc_weight_next=0.5 if options.inertial_acc_timing == "trapezoid" else 0.0,
    )


def dropout_gravity_weights(w_acc: Array, dropout_mask: NDArray[np.bool_], sigma_g: float) -> Array:
    """Gravity residual weights with the effective σ capped at ``sigma_g`` across gyro dropouts.

    In a dropout the gyro says nothing, so the accelerometer direction is the only tilt information: the
    magnitude / local-spread inflation of σ (meant for linear accelerations the gyro bridges) would leave the
    tilt to the weak smoothness prior. The dropout samples and the sample before each (whose step ends in the
    gap) get w = max(w, 1/σ²); samples without a valid reading (w = 0) stay at 0.

    Args:
        w_acc: (T,) weights 1/σ_eff² of the gravity residual.
        dropout_mask: (T,) bool, True on dropout samples.
        sigma_g: the cap, g.
    Returns:
        (T,) weights.
    """
    gap = np.asarray(dropout_mask, dtype=bool).copy()
    gap[:-1] |= gap[1:].copy()
    return np.where(gap & (w_acc > 0.0), np.maximum(w_acc, 1.0 / sigma_g**2), w_acc)


def step_change_weights(term: InertialTerm, omega: Array, factor: float) -> Array:
    """Velocity residual weights with σ_f,t² = σ_f² + (c |Δu_t|)², Δu_t the step's change of specific force.

    |Δu_t| = |R_{t+1} a_{t+1} - R_t a_t| = |Exp(ω_t Δt_t) a_{t+1} - a_t| (body frame of t, from the measured
    rates, so the weights stay fixed while the orientation is solved). The step integrates one sample over
    Δt_t, so where the specific force jumps within a step (taps, jerks) the sample stands for the step's
    integral least well (c = ½ is the gap between the rectangle and the trapezoid rule); there σ_f grows and
    a spurious velocity kick no longer tilts the trajectory around it. Smooth motion keeps σ_f. (On BROAD the
    body-frame change a_{t+1} - a_t carries all of the effect: with the rotation part alone the scores stay.)

    Args:
        term: the residual data (its ``acc`` in the timing the term integrates, (3, T)).
        omega: (T, 3) rates the gyro residual integrates over each step (timing-shifted, invalid zeroed), rad/s.
        factor: c (0 returns the weights unchanged).
    Returns:
        (T-1,) weights (0 where they were 0).
    """
    if factor == 0.0:
        return term.w_vel
    acc = term.acc.T
    step = kernels.qexp(np.ascontiguousarray((omega[:-1] * term.dt[:, None]).T))
    change = quat.rotate(step.T, acc[1:]) - acc[:-1]
    var = (1.0 / np.where(term.w_vel > 0.0, term.w_vel, 1.0)) / term.dt**2
    var = var + factor**2 * np.einsum("ni,ni->n", change, change)
    return np.where(term.w_vel > 0.0, 1.0 / (var * term.dt**2), 0.0)


def _world_force(q: Array, term: InertialTerm) -> tuple[Array, Array]:
    """Rotation matrices (3, 3, T) and u_t = R_t a_t - g e_z (3, T)."""
    R = kernels.rotmat(q)
    a = term.acc
    u = np.stack([R[i, 0] * a[0] + R[i, 1] * a[1] + R[i, 2] * a[2] for i in range(3)])
    u[2] -= term.g_mag
    return R, u


def residuals(q: Array, v: Array, term: InertialTerm) -> tuple[Array, Array]:
    """Velocity residuals r (3, T-1) and the rotation matrices (3, 3, T) at q (4, T) and v (3, T)
    (or (6, T): velocity then position; the position residuals are :func:`position_residuals`)."""
    R, u = _world_force(q, term)
    c0, c1 = 1.0 - term.acc_weight_next, term.acc_weight_next
    r = v[:3, 1:] - v[:3, :-1] - (c0 * u[:, :-1] + c1 * u[:, 1:]) * term.dt
    return r, R


def position_residuals(v: Array, term: InertialTerm) -> Array:
    """k_t = p_{t+1} - p_t - v_t Δt (3, T-1) of the (6, T) state [v; p]."""
    return v[3:, 1:] - v[3:, :-1] - v[:3, :-1] * term.dt


def _sq(w: Array, x: Array) -> float:
    return 0.5 * float(np.dot(w, np.einsum("in,in->n", x, x)))


def cost(r: Array, v: Array, term: InertialTerm) -> float:
    """½ Σ w_vel |r_t|² + ½ Σ w_prior |v_t|² (+ ½ Σ w_kin |k_t|² + ½ Σ w_pos |p_t|² with a position)."""
    total = _sq(term.w_vel, r) + _sq(term.w_prior, v[:3])
    if term.w_kin is not None and term.w_pos is not None:
        total += _sq(term.w_kin, position_residuals(v, term)) + _sq(term.w_pos, v[3:])
    return total


def add_normal_terms(
    A: Array, U: Array, grad: Array, r: Array, R: Array, v: Array, term: InertialTerm
) -> tuple[Array, Array, Array]:
    """Append the velocity block to the normal equations of the orientation (and bias) state.

    Args:
        A: (m, m, T), U: (m, m, T-1), grad: (m, T): the blocks of :func:`gauss_newton.linearize`; rows 0-2
            are δ_t.
        r: (3, T-1) velocity residuals; R: (3, 3, T) rotation matrices; v: (3, T) or (6, T) [v; p].
        term: the residual data.
    Returns:
        (M, M, T), (M, M, T-1), (M, T) with M = m + 3 (v_t the last three components) or m + 6 (v_t, p_t).
    """
    m, _, T = A.shape
    M = m + v.shape[0]
    A2 = np.zeros((M, M, T))
    U2 = np.zeros((M, M, T - 1))
    g2 = np.zeros((M, T))
    A2[:m, :m] = A
    U2[:m, :m] = U
    g2[:m] = grad
    w = term.w_vel
    dt = term.dt
    J0, J1 = _velocity_jacobians(R, term)
    _add_velocity_gradient(g2, m, J0, J1, r, v, term)

    def jtj(P: list[Array], Q: list[Array]) -> list[list[Array]]:
        return [
            [P[0][i] * Q[0][k] + P[1][i] * Q[1][k] + P[2][i] * Q[2][k] for k in range(3)] for i in range(3)
        ]

    def add_jtj(P: list[Array], sl: slice) -> None:
        # w PᵀP into the δ-δ entries: each symmetric pair computed once (the products commute exactly).
        for i in range(3):
            for j in range(i, 3):
                wh = w * (P[0][i] * P[0][j] + P[1][i] * P[1][j] + P[2][i] * P[2][j])
                A2[i, j, sl] += wh
                if j != i:
                    A2[j, i, sl] += wh

    if J0 is not None:
        add_jtj(J0, slice(None, -1))
        for i in range(3):
            for j in range(3):
                # δ_t with v_t: J0ᵀ W (-I); with v_{t+1}: J0ᵀ W I
                wj = w * J0[j][i]
                A2[i, m + j, :-1] -= wj
                A2[m + j, i, :-1] -= wj
                U2[i, m + j] += wj
    if J1 is not None:
        add_jtj(J1, slice(1, None))
        for i in range(3):
            for j in range(3):
                # δ_{t+1} with v_{t+1}: J1ᵀ W I (block t+1); v_t with δ_{t+1}: (-I) W J1 (upper block)
                wj = w * J1[j][i]
                A2[i, m + j, 1:] += wj
                A2[m + j, i, 1:] += wj
                U2[m + j, i] -= wj
    if J0 is not None and J1 is not None:
        H01 = jtj(J0, J1)
        for i in range(3):
            for j in range(3):
                U2[i, j] += w * H01[i][j]
    for k in range(3):
        A2[m + k, m + k, :-1] += w
        A2[m + k, m + k, 1:] += w
        A2[m + k, m + k] += term.w_prior
        U2[m + k, m + k] -= w
    if M == m + 6:
        assert term.w_kin is not None
        wk = term.w_kin
        for i in range(3):
            iv, ip = m + i, m + 3 + i
            A2[ip, ip, :-1] += wk
            A2[ip, ip, 1:] += wk
            A2[ip, ip] += term.w_pos
            A2[iv, iv, :-1] += wk * dt * dt
            A2[iv, ip, :-1] += wk * dt
            A2[ip, iv, :-1] += wk * dt
            U2[ip, ip] -= wk
            U2[iv, ip] -= wk * dt
    return A2, U2, g2


def _velocity_jacobians(R: Array, term: InertialTerm) -> tuple[list[Array] | None, list[Array] | None]:
    """∂r_t/∂δ_t =: J0 and ∂r_t/∂δ_{t+1} =: J1 of the velocity residuals, each as three (3, T-1) rows.

    r_t depends on δ_t through c0 Δt R_t hat(a_t) and on δ_{t+1} through c1 Δt R_{t+1} hat(a_{t+1}); row j of
    J = cΔt R[j, :] hat(a) = -cΔt (a × R[j, :])ᵀ. None where c = 0.
    """
    c0, c1 = 1.0 - term.acc_weight_next, term.acc_weight_next
    jac: list[list[Array] | None] = []
    for c, sl in ((c0, slice(None, -1)), (c1, slice(1, None))):
        if c == 0.0:
            jac.append(None)
            continue
        a = term.acc[:, sl]
        jac.append([-(c * term.dt) * kernels.cross(a, R[j, :, sl]) for j in range(3)])
    return jac[0], jac[1]


def _add_velocity_gradient(
    g2: Array,
    m: int,
    J0: list[Array] | None,
    J1: list[Array] | None,
    r: Array,
    v: Array,
    term: InertialTerm,
) -> None:
    """Add the velocity (and position) terms' gradient to g2 (M, T) in place; rows m.. are [v_t, (p_t)]."""
    w = term.w_vel

    def jtr(P: list[Array]) -> Array:
        return P[0] * r[0] + P[1] * r[1] + P[2] * r[2]

    for i in range(3):
        if J0 is not None:
            g2[i, :-1] += w * jtr([J0[0][i], J0[1][i], J0[2][i]])
        if J1 is not None:
            g2[i, 1:] += w * jtr([J1[0][i], J1[1][i], J1[2][i]])
    g2[m : m + 3, :-1] -= w * r
    g2[m : m + 3, 1:] += w * r
    g2[m : m + 3] += term.w_prior * v[:3]
    if v.shape[0] == 6:
        assert term.w_kin is not None and term.w_pos is not None
        r_pos = position_residuals(v, term)
        wk = term.w_kin
        g2[m + 3 :, :-1] -= wk * r_pos
        g2[m + 3 :, 1:] += wk * r_pos
        g2[m : m + 3, :-1] -= wk * term.dt * r_pos
        g2[m + 3 :] += term.w_pos * v[3:]


def gradient(
    ctx: _Context, x: _State, ev: Any, r: Array | None, R: Array | None
) -> tuple[Array, Array | None]:
    """The gradient of :func:`linearize` alone, with the same arithmetic (for the report after convergence).

    Returns:
        (M, T) gradient on [δ_t, (b_t,) (v_t, p_t)] and the border states' gradient (k,) or None.
    """
    p = ctx.p
    if x.s is not None:
        p.omega_c = ctx.omega0 + x.s[:, None] * ctx.omega_ref
        p.rot_cache = None
    _, _, grad, _, Dg = gn.linearize(p, ev, x.b, hessian=False)
    g_border = None if Dg is None else Dg[3]
    if ctx.term is not None:
        assert x.v is not None and r is not None and R is not None
        m = grad.shape[0]
        g2 = np.zeros((m + x.v.shape[0], grad.shape[1]))
        g2[:m] = grad
        J0, J1 = _velocity_jacobians(R, ctx.term)
        _add_velocity_gradient(g2, m, J0, J1, r, x.v, ctx.term)
        grad = g2
    if x.s is not None:
        assert ctx.scale_info is not None
        bias = x.b if (x.b is not None and x.b.ndim == 1) else None
        g_s = scale_terms(p, ev, bias, x.s, ctx.omega_ref, ctx.scale_info)[3]
        g_border = g_s if g_border is None else np.concatenate([g_border, g_s])
    return grad, g_border


def scale_terms(
    p: Any, ev: Any, b: Array | None, s: Array, omega0: Array, info: float
) -> tuple[Array, Array | None, Array, Array]:
    """Normal-equation pieces of a per-axis gyro scale state s (zero-mean prior 1/σ_s²).

    The correction scales the rate averaged over 1 s, ω̄_t (``omega0`` here), not the raw rate: φ_t =
    (ω_t + s ⊙ ω̄_t - b) Δt. With the raw rate the fit would shrink s toward -1 wherever the gyro noise is
    large next to the motion (errors in variables: (1 + s) also scales the noise); the average leaves the
    noise out. ∂e_t/∂s = J_φ diag(ω̄_t) Δt with J_φ = ∂e/∂φ (:func:`orientrack.trajectory.cost.gyro_jacobians`);
    the rest pseudo-measurement ω_t + s ⊙ ω̄_t - b has ∂/∂s = diag(ω̄_t).

    Args:
        p: the gauss_newton problem (its omega_c already scaled by 1 + s); ev: its evaluation at the point.
        b: constant bias (3,) or None; s: (3,); omega0: (3, T) ω̄, the rates the scale applies to;
        info: 1/σ_s².
    Returns:
        C_s (3, 3, T) (δ_t with s), D_bs (3, 3) (bias with s) or None, D_ss (3, 3), g_s (3,).
    """
    e, phi = ev.e.T, ev.phi.T
    J_a, J_b, J_phi = gyro_jacobians(e, ev.step.T, phi)
    assert J_phi is not None
    wr = (omega0[:, :-1] * p.dt * p.gyro_valid).T  # (N, 3)
    Js = J_phi * wr[:, None, :]
    w = p.w_gyro[:, None, None]
    T = omega0.shape[1]
    C = np.zeros((T, 3, 3))
    C[:-1] += np.einsum("nki,nkj->nij", J_a, w * Js)
    C[1:] += np.einsum("nki,nkj->nij", J_b, w * Js)
    D_ss = np.einsum("nki,nkj->ij", Js, w * Js) + info * np.eye(3)
    g_s = np.einsum("nki,nk->i", w * Js, e) + info * s
    D_bs = None
    if b is not None:
        Jb = -J_phi * (p.dt * p.gyro_valid)[:, None, None]
        D_bs = np.einsum("nki,nkj->ij", Jb, w * Js)
    if p.w_rest is not None:
        wrest = p.w_rest
        D_ss += np.diag(np.sum(wrest * omega0**2, axis=1))
        g_s += np.sum(wrest * omega0 * (p.omega_c - (0.0 if b is None else b[:, None])), axis=1)
        if D_bs is not None:
            D_bs -= np.diag(np.sum(wrest * omega0, axis=1))
    return C.transpose(1, 2, 0), D_bs, D_ss, g_s


@dataclass
class _Context:
    p: Any
    term: InertialTerm | None
    omega0: Array  # (3, T) rates before the scale correction (only with a scale state)
    omega_ref: Array  # (3, T) the 1 s average of omega0, which the scale correction multiplies (idem)
    scale_info: float | None  # 1/σ_s², None without a scale state


@dataclass
class _State:
    q: Array  # (4, T)
    b: Array | None  # (3,) or (3, T)
    s: Array | None  # (3,)
    v: Array | None  # (3, T) or (6, T)


def evaluate(ctx: _Context, x: _State) -> tuple[Any, Array | None, Array | None, float]:
    """(gauss_newton evaluation, velocity residuals, rotation matrices, total cost) at x."""
    p = ctx.p
    if x.s is not None:
        p.omega_c = ctx.omega0 + x.s[:, None] * ctx.omega_ref
        p.step_cache = p.rot_cache = None
    ev = gn.evaluate(p, x.q, x.b)
    c = ev.cost
    r = R = None
    if ctx.term is not None:
        assert x.v is not None
        r, R = residuals(x.q, x.v, ctx.term)
        c += cost(r, x.v, ctx.term)
    if x.s is not None and ctx.scale_info is not None:
        c += 0.5 * ctx.scale_info * float(x.s @ x.s)
    return ev, r, R, c


def linearize(
    ctx: _Context, x: _State, ev: Any, r: Array | None, R: Array | None
) -> tuple[Array, Array, Array, Array | None, Array | None]:
    """Block-tridiagonal normal equations on [δ_t, (b_t,) (v_t, p_t)] and the dense border [b, s].

    Returns diag (M, M, T), upper (M, M, T-1), grad (M, T), border (M, k, T) or None, [D; g] (k+1, k) or None.
    """
    p = ctx.p
    if x.s is not None:
        p.omega_c = ctx.omega0 + x.s[:, None] * ctx.omega_ref
        p.rot_cache = None
    A, U, grad, C, Dg = gn.linearize(p, ev, x.b)
    if ctx.term is not None:
        assert x.v is not None and r is not None and R is not None
        A, U, grad = add_normal_terms(A, U, grad, r, R, x.v, ctx.term)
    M, T = grad.shape
    if x.s is None:
        if C is None:
            return A, U, grad, None, None
        border = np.zeros((M, 3, T))
        border[:3] = C
        return A, U, grad, border, Dg
    assert ctx.scale_info is not None
    bias = x.b if (x.b is not None and x.b.ndim == 1) else None
    C_s, D_bs, D_ss, g_s = scale_terms(p, ev, bias, x.s, ctx.omega_ref, ctx.scale_info)
    k = 3 if C is None else 6
    border = np.zeros((M, k, T))
    border[:3, k - 3 :] = C_s
    D = np.zeros((k + 1, k))
    D[k - 3 : k, k - 3 :] = D_ss
    D[k, k - 3 :] = g_s
    if C is not None:
        assert Dg is not None and D_bs is not None
        border[:3, :3] = C
        D[:3, :3] = Dg[:3]
        D[:3, 3:] = D_bs
        D[3:6, :3] = D_bs.T
        D[k, :3] = Dg[3]
    return A, U, grad, border, D


def _state_order(U: Array) -> tuple[NDArray[np.intp], int]:
    """The order of the per-sample states (in groups of 3) that gives the narrowest band, and its width.

    With [δ_t, v_t] the velocity residual's coupling δ_t - v_{t+1} sets the band at 11; with [v_t, δ_t] it is
    8, and the banded Cholesky's cost falls with the square of the width.

    Args:
        U: (M, M, T-1) upper blocks H[t, t+1].
    Returns:
        ((M,) permutation of the state components, lower bandwidth kd in that order).
    """
    M = U.shape[0]
    pattern = np.any(U != 0.0, axis=2)
    groups = np.arange(M).reshape(-1, 3)
    best: tuple[NDArray[np.intp], int] | None = None
    for order in (groups.ravel(), groups[::-1].ravel()):
        kd = banded.block_bandwidth(pattern[np.ix_(order, order)])
        if best is None or kd < best[1]:
            best = (order, kd)
    assert best is not None
    return best


def _solve_step(
    A: Array, U: Array, grad: Array, border: Array | None, Dg: Array | None, damping: float
) -> tuple[Array, Array | None]:
    """LM step (H + λ diag H) δ = -g with the per-sample states in :func:`_state_order`'s order
    (:func:`orientrack.trajectory.gauss_newton._solve_step`). Returns δ as (M, T) in the blocks' order and the
    border states' step (k,) or None.
    """
    order, kd = _state_order(U)
    return gn._solve_step(A, U, grad, border, Dg, damping, order=order, bandwidth=kd)


def _retract(x: _State, dx: Array, dy: Array | None) -> _State:
    q = kernels.qmul(x.q, kernels.qexp(dx[:3]))
    q /= np.sqrt(np.einsum("in,in->n", q, q))
    n_v = 0 if x.v is None else x.v.shape[0]
    m = dx.shape[0] - n_v
    b, s = x.b, x.s
    k = 0
    if b is not None:
        if b.ndim == 2:
            b = b + dx[3:6]
        else:
            assert dy is not None
            b = b + dy[:3]
            k = 3
    if s is not None:
        assert dy is not None
        s = s + dy[k : k + 3]
    v = None if x.v is None else x.v + dx[m:]
    return _State(q, b, s, v)


def levenberg_marquardt(
    p: Any,
    term: InertialTerm | None,
    q_init: Array,
    options: SolverOptions,
    progress: Callable[[int, int, float], None] | None = None,
) -> dict[str, Any]:
    """LM on [q, (b,) (v,) (s)] from q_init ((T, 4)), v = 0, s = 0. Returns the SolveResult fields it
    determines (as :func:`gauss_newton.levenberg_marquardt`, plus ``velocity_m_s`` and ``gyro_scale``)."""
    start = time.perf_counter()
    max_it = options.max_iterations if options.max_iterations is not None else 50
    T = q_init.shape[0]
    b = gn.initial_bias_state(p, T)
    scale_info = None
    s = None
    if options.gyro_scale_prior is not None:
        if p.bias == "random_walk":
            raise OrientrackError(
                "expected a constant or no gyro bias with gyro_scale_prior, got a random walk"
            )
        scale_info = 1.0 / options.gyro_scale_prior**2
        s = np.zeros(3)
    v = None if term is None else np.zeros((3 if term.w_kin is None else 6, T))
    omega0 = omega_ref = np.zeros((3, 0))  # used only with a scale state
    if s is not None:
        omega0 = p.omega_c.copy()
        omega_ref = problem.moving_average_s(p.omega, np.append(p.dt, p.dt[-1]), problem.SCALE_WINDOW_S).T
    ctx = _Context(p, term, omega0, np.ascontiguousarray(omega_ref), scale_info)
    x = _State(np.ascontiguousarray(q_init.T), b, s, v)
    ev, r, R, c = evaluate(ctx, x)
    history = [c]
    damping = options.initial_damping
    converged = False
    message = f"reached max_iterations={max_it}"
    it = 0
    lin = linearize(ctx, x, ev, r, R)
    final_grad: tuple[Array, Array | None] | None = None
    while it < max_it:
        A, U, grad, border, Dg = lin
        k = 0 if border is None else border.shape[1]
        gmax = float(np.max(np.abs(grad)))
        if Dg is not None:
            gmax = max(gmax, float(np.max(np.abs(Dg[k]))))
        if gmax <= options.gradient_tolerance * (1.0 + c):
            converged, message = True, "gradient below tolerance"
            break
        it += 1
        accepted = False
        while damping <= gn._MAX_DAMPING:
            try:
                dx, dy = _solve_step(A, U, grad, border, Dg, damping)
            except np.linalg.LinAlgError:
                damping = max(damping * 10.0, 1e-6)
                continue
            predicted = gn._predicted_decrease(A, grad, Dg if border is not None else None, dx, dy, damping)
            if predicted <= options.tolerance * c:
                break
            x_new = _retract(x, dx, dy)
            new = evaluate(ctx, x_new)
            if np.isfinite(new[3]) and new[3] <= c:
                accepted = True
                break
            damping *= gn._DAMPING_UP
        if not accepted:
            converged = True
            if damping <= gn._MAX_DAMPING:
                # As in gauss_newton: the step's model decrease is below the relative-decrease tolerance,
                # so stop without evaluating it.
                message = f"predicted relative decrease {predicted / max(c, 1e-300):.2g} below tolerance"
            else:
                message = "no decrease even with the largest damping (at a minimum up to rounding)"
            if x.s is not None:
                evaluate(ctx, x)  # leave the problem's rates at the accepted scale
            history.append(c)
            break
        decrease = c - new[3]
        n_v = 0 if x.v is None else x.v.shape[0]
        step_max = float(np.max(np.abs(dx[: dx.shape[0] - n_v])))
        if dy is not None:
            step_max = max(step_max, float(np.max(np.abs(dy))))
        old = c
        x = x_new
        ev, r, R, c = new
        damping = max(damping / gn._DAMPING_DOWN, 1e-15)
        history.append(c)
        if progress is not None:
            progress(it, max_it, c)
        stop = gn.stop_message(decrease, old, step_max, options)
        if stop is not None:
            converged, message = True, stop
        if converged or it >= max_it:
            # Only the reported gradient norm needs the new point's linearisation: no normal-matrix blocks.
            final_grad = gradient(ctx, x, ev, r, R)
            break
        lin = linearize(ctx, x, ev, r, R)
    if final_grad is None:
        k = 0 if lin[3] is None else lin[3].shape[1]
        final_grad = (lin[2], None if lin[4] is None else lin[4][k])
    gnorm = gn._gradient_norm(*final_grad)
    cov = None
    if options.covariance and options.cost == "full":
        A, U, _, border, D = linearize(ctx, x, ev, r, R)
        k = 0 if border is None else border.shape[1]
        cov = gn.orientation_covariance(A, U, border, None if D is None else D[:k])
    return {
        "orientation_cov": cov,
        "q_world_body": np.ascontiguousarray(x.q.T),
        "bias_rad_s": gn.bias_output(x.b),
        "cost_history": np.asarray(history),
        "iterations": it,
        "gradient_norm": gnorm,
        "seconds": time.perf_counter() - start,
        "converged": converged,
        "message": message,
        "velocity_m_s": None if x.v is None else np.ascontiguousarray(x.v[:3].T) * G_M_S2,
        "gyro_scale": None if x.s is None else 1.0 + x.s,
    }
