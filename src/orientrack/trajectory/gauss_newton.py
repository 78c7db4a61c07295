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

Speed. Everything per sample is written out component-wise on component-major arrays ((4, T) quaternions,
(3, T) vectors, (3, 3, T) blocks), so NumPy's inner loops run over T rather than over axes of length 3
(several times slower), and the 3x3 algebra uses closed forms instead of batched matrix products. The passes
run over chunks of samples (``_CHUNK``) so that their temporaries stay in the CPU cache; small angles use
Taylor series instead of sin/cos/atan2; and long reductions use einsum, not BLAS (threaded BLAS on such thin
products costs more in thread overhead than it saves, badly so on a busy machine).
The Jacobians are those of :func:`orientrack.trajectory.cost.gyro_jacobians` and
:func:`orientrack.trajectory.cost.gravity_jacobian`; tests check the assembled system against central
differences of the cost.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import quat
from orientrack.calibration import moving_average
from orientrack.so3 import right_jacobian_inv
from orientrack.trajectory import banded
from orientrack.trajectory.cost import _jr_coeffs, _jr_inv_coeff, gravity_direction_to_quat, robust_rho_weight
from orientrack.trajectory.integrate import integrate_gyro
from orientrack.trajectory.options import SolverOptions
from orientrack.trajectory.rest import detect_rest

Array = NDArray[np.float64]

_MAX_DAMPING = 1e12
_DAMPING_UP = 10.0  # after a rejected step
_DAMPING_DOWN = 3.0  # after an accepted step (slower than up: fewer rejections on kinks)
_CHUNK = 8192  # samples per pass of evaluate / linearize / _retract: their temporaries stay in the CPU cache


@dataclass
class _Problem:
    dt: Array  # (T-1,)
    omega: Array  # (T, 3), invalid samples zeroed
    gyro_valid: NDArray[np.bool_]  # (T-1,)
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
    omega_c: Array = None  # type: ignore[assignment]  # (3, T) component-major copy of omega
    acc_c: Array = None  # type: ignore[assignment]  # (3, T) component-major copy of acc

    b_init: Array = field(default_factory=lambda: np.zeros(3))  # (3,) starting bias
    w_rest: Array | None = None  # (T,) 1/σ_ω² on rest samples (zero-rate pseudo-measurement ω_t - b = 0)
    # Without a bias state φ_t, Exp(φ_t) and its matrix never change: computed once, on first use.
    step_cache: Array | None = None
    rot_cache: Array | None = None

    def __post_init__(self) -> None:
        self.omega_c = np.ascontiguousarray(self.omega.T)
        self.acc_c = np.ascontiguousarray(self.acc.T)


_NOISE_PER_REST_STD = 2.5
_NOISE_FALLBACK_RAD_S = 0.02


def gyro_noise_from_rest(omega: Array, rest: NDArray[np.bool_] | None) -> float:
    """The gyro weight's σ_ω when not given: 2.5 × the gyro standard deviation on rest samples (median over
    axes), clamped to [0.002, 0.05] rad/s; 0.02 rad/s without enough rest samples.

    The factor 2.5 is what the real-data tuning found best on both ECE276A (rest std 0.010 rad/s, best σ_ω
    0.02-0.025) and BROAD (rest std 0.002 rad/s, best σ_ω 0.005): the residual covers more than white noise
    (quantisation, scale and timing errors), roughly in proportion to it.
    """
    if rest is None or rest.sum() < 20:
        return _NOISE_FALLBACK_RAD_S
    w = omega[rest]
    w = w[np.all(np.isfinite(w), axis=-1)]
    if w.shape[0] < 20:
        return _NOISE_FALLBACK_RAD_S
    std = float(np.median(np.std(w, axis=0)))
    return float(np.clip(_NOISE_PER_REST_STD * std, 0.002, 0.05))


_SCALE_WINDOW_S = 1.0  # the scale term uses the rate averaged over this window (vibration averages out)
_ACC_LOCAL_WINDOW_S = 0.2  # window of the local accelerometer spread


def _moving_average(x: Array, dt: Array, window_s: float) -> Array:
    """Centred moving average of (N, 3) rates over about ``window_s`` (edges use the samples available)."""
    return moving_average(x, max(1, int(round(window_s / float(np.median(dt))))))


def _local_spread(x: Array, dt: Array, window_s: float) -> Array:
    """(T,) RMS deviation of (T, 3) samples from their centred moving average, averaged over ``window_s``."""
    mean = np.concatenate([_moving_average(x[:-1], dt, window_s), x[-1:]])
    dev2 = np.sum((x - mean) ** 2, axis=-1)
    return np.sqrt(np.concatenate([_moving_average(dev2[:-1, None], dt, window_s)[:, 0], dev2[-1:]]))


_BIAS_WINDOWS_S = (2.0, 20.0)  # windows of the gravity-based initial bias estimate, one round each
_BIAS_FIRST_ROUNDS_SAMPLES = 200_000
_BIAS_WINDOWS_PER_WINDOW = 8  # overlapping windows: a new one starts every window / 8
_BIAS_INIT_ROUNDS = 3  # Cauchy IRLS rounds of that estimate
_BIAS_INIT_MAX_RAD_S = 0.5  # larger estimates are not trusted (start from zero instead)


def _bias_from_gravity(
    dt: Array,
    gyro_ok: NDArray[np.bool_],
    acc_unit: Array,
    w_acc: Array,
    q_gyro: Array,
    bias_info: float,
    window_s: float,
) -> Array:
    """(3,) correction to the gyro bias that q_gyro was integrated with, from the accelerometer's gravity
    direction over windows of ``window_s``; zeros when there are too few windows or the estimate is implausible.

    Over a window [s, e) the gyro integration q_gyro predicts the gravity direction at e from the one measured
    at s: ĝ_e = R_eᵀ R_s â_s. A bias correction b turns the end orientation by δ = -M b (body frame at e,
    first order), M = R_eᵀ Σ_k R_{k+1} Δt_k over the window's valid gyro steps, so â_e ≈ ĝ_e - [ĝ_e]× M b:
    linear least squares in b over overlapping windows (weights from the gravity weights of both ends,
    a zero-mean prior of information ``bias_info``, Cauchy reweighting against windows with linear
    acceleration). Only the solver's starting point; the solver itself then estimates the bias.

    Args:
        dt: (T-1,) s; gyro_ok: (T-1,) valid gyro steps; acc_unit: (T, 3) unit accelerometer directions;
        w_acc: (T,) gravity weights (0 where skipped); q_gyro: (T, 4) wxyz gyro integration;
        bias_info: 1/σ_b² (rad/s)⁻²; window_s: window length in s.
    """
    T = q_gyro.shape[0]
    W = max(1, int(round(window_s / float(np.median(dt)))))
    start = np.arange(0, T - W, max(1, W // _BIAS_WINDOWS_PER_WINDOW))
    start = start[(w_acc[start] > 0) & (w_acc[start + W] > 0)]
    if start.shape[0] < 3:
        return np.zeros(3)
    end = start + W
    R = _rotmat(np.ascontiguousarray(q_gyro.T))  # (3, 3, T)
    S = np.zeros((3, 3, T))  # S[:, :, t] = Σ_{k<t} R_{k+1} Δt_k
    np.cumsum(R[:, :, 1:] * (dt * gyro_ok), axis=-1, out=S[:, :, 1:])
    R_s, R_e = R[:, :, start].transpose(2, 0, 1), R[:, :, end].transpose(2, 0, 1)
    g_world = np.einsum("nij,nj->ni", R_s, acc_unit[start])
    g_hat = np.einsum("nji,nj->ni", R_e, g_world)
    r0 = acc_unit[end] - g_hat
    M = np.einsum("nji,jkn->nik", R_e, S[:, :, end] - S[:, :, start])
    J = np.cross(g_hat[:, :, None], M, axis=1)  # [ĝ]× M, column by column
    # Each window stands for its W samples (the solver sees them all), shared by the overlapping windows.
    share = W / max(1, W // _BIAS_WINDOWS_PER_WINDOW)
    w = W / share / (1.0 / w_acc[start] + 1.0 / w_acc[end])
    irls = np.ones_like(w)
    b = np.zeros(3)
    for _ in range(_BIAS_INIT_ROUNDS):
        wi = w * irls
        H = np.einsum("n,nki,nkj->ij", wi, J, J) + bias_info * np.eye(3)
        b = -np.linalg.solve(H, np.einsum("n,nki,nk->i", wi, J, r0))
        r = r0 + np.einsum("nij,j->ni", J, b)
        irls = 1.0 / (1.0 + np.einsum("ni,ni->n", r, r) * w * share / (4.0 * W))  # Cauchy, scale 2 (whitened)
    if not np.all(np.isfinite(b)) or np.max(np.abs(b)) > _BIAS_INIT_MAX_RAD_S:
        return np.zeros(3)
    return b


def build_problem(
    t_s: Array, omega: Array, acc: Array, options: SolverOptions, dropout_mask: NDArray[np.bool_] | None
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

    if options.gyro_timing == "backward":
        # The sample at t+1 describes the interval [t, t+1] (BROAD's gyro): shift rates and validity by one.
        omega_eff = np.concatenate([omega_eff[1:], omega_eff[-1:]], axis=0)
        shifted_ok = finite_w[1:].copy()
        if dropout_mask is not None:
            shifted_ok &= ~dropout_mask[1:]
        gyro_ok = shifted_ok
    rest = None
    if options.rest_detection:
        rest = detect_rest(t_s, omega, acc, window_s=options.rest_window_s, invalid=~np.append(gyro_ok, True))
    sigma_rate = (
        gyro_noise_from_rest(omega, rest) if options.gyro_noise_rad_s is None else options.gyro_noise_rad_s
    )
    var_rate = np.full(T - 1, sigma_rate**2)
    if options.gyro_scale_sigma > 0.0:
        rate_norm = np.linalg.norm(_moving_average(omega_eff[:-1], dt, _SCALE_WINDOW_S), axis=-1)
        var_rate = var_rate + (options.gyro_scale_sigma * rate_norm) ** 2
    sigma_w = np.sqrt(var_rate) * dt
    # Dropout steps: a zero-rate random walk (prior mean "no rotation"). Two ways of making it keep turning
    # did not help on ECE276A (leave-one-out, "learned" preset). A prior mean that blends, over time, the
    # rates measured 0.1-0.3 s before and after each gap left tilt the same (±0.01 deg) and made heading
    # much worse: median rms_deg 1.80 -> 3.9-5.1 deg (0.2 s windows: set 4 13 -> 54, set 5 4.4 -> 47). Across
    # these gaps the rig's rate does not follow the rates on either side. A constant-rate (second-order)
    # prior was tried on the set 2, 4 and 5 gaps alone.
    # Their in-gap tilt went 1.6 -> 1.4-2.2, 1.9 -> 2.0-2.6 and 2.8 -> 3.2-5.1 deg over σ_α 0.1-3 rad/s².
    # The heading change inside a gap is not observed, and a zero mean invents none.
    sigma_d = options.dropout_rate_sigma_rad_s * dt
    w_gyro = np.where(gyro_ok, 1.0 / sigma_w**2, 1.0 / sigma_d**2)
    acc_unit = np.where(acc_ok[:, None], acc_safe / np.where(acc_ok, acc_norm, 1.0)[:, None], 0.0)
    var = np.full(T, options.acc_noise_g**2)
    if options.acc_magnitude_sigma is not None:
        dev = np.where(acc_ok, acc_norm - 1.0, 0.0)
        var = var + (options.acc_magnitude_sigma * dev) ** 2
    if options.acc_local_std_factor > 0.0:
        var = var + (options.acc_local_std_factor * _local_spread(acc_safe, dt, _ACC_LOCAL_WINDOW_S)) ** 2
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
        assert options.bias_random_walk_rad_s2 is not None
        w_rw = 1.0 / (options.bias_random_walk_rad_s2**2 * dt)
    w_rest = None
    if bias != "none" and rest is not None and rest.any():
        w_rest = rest / sigma_rate**2
    problem = _Problem(
        w_rest=w_rest,
        dt=dt, omega=omega_eff, gyro_valid=gyro_ok, w_gyro=w_gyro, acc=acc_unit, w_acc=w_acc,
        loss=options.robust_loss, loss_scale=options.robust_scale, fix_q0=False, q_ref=q_ref, prior_info=info,
        bias=bias, bias_info=1.0 / options.bias_prior_rad_s**2, w_rw=w_rw,
    )  # fmt: skip
    # Start the bias at the mean rate over rest samples (when there are any): the initial trajectory is then
    # integrated with corrected rates, far closer to the optimum than with b = 0 (fewer iterations).
    # Without rest samples, estimate it from how the measured gravity direction turns relative to the
    # integrated gyro (:func:`_bias_from_gravity`): a bias that starts far off otherwise costs many iterations.
    if w_rest is not None:
        rest_rates = omega[w_rest > 0]
        problem.b_init = rest_rates[np.all(np.isfinite(rest_rates), axis=-1)].mean(axis=0)
    elif bias != "none":
        # Short windows first (valid for a large bias), then long ones around that estimate (more precise).
        # The first rounds only need a linearisation point for the last one: at most 2e5 samples.
        b_est = np.zeros(3)
        for i, window_s in enumerate(_BIAS_WINDOWS_S):
            m = T if i == len(_BIAS_WINDOWS_S) - 1 else min(T, _BIAS_FIRST_ROUNDS_SAMPLES)
            rates = omega_eff[:m] - b_est
            rates[:-1][~gyro_ok[: m - 1]] = 0.0
            q_gyro = integrate_gyro(t_s[:m], rates, q0=q_ref, dropout_mask=None)
            b_est = b_est + _bias_from_gravity(
                dt[: m - 1], gyro_ok[: m - 1], acc_unit[:m], w_acc[:m], q_gyro, problem.bias_info, window_s
            )
        problem.b_init = b_est
    start_rates = omega_eff - problem.b_init
    start_rates[:-1][~gyro_ok] = 0.0
    q_init = integrate_gyro(t_s, start_rates, q0=q_ref, dropout_mask=None)
    return problem, q_init, n_gyro_skip, n_acc_skip


# ---------------------------------------------------------------- component-major helpers
# Quaternions are (4, N) arrays of rows w, x, y, z; vectors (3, N); 3x3 blocks (3, 3, N).


def _qmul(a: Array, b: Array) -> Array:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[0] = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    out[1] = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
    out[2] = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
    out[3] = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
    return out


def _qconj_mul(a: Array, b: Array) -> Array:
    """a* ⊗ b without forming a*."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[0] = w1 * w2 + x1 * x2 + y1 * y2 + z1 * z2
    out[1] = w1 * x2 - x1 * w2 - y1 * z2 + z1 * y2
    out[2] = w1 * y2 + x1 * z2 - y1 * w2 - z1 * x2
    out[3] = w1 * z2 - x1 * y2 + y1 * x2 - z1 * w2
    return out


_EXP_SERIES_BELOW = 0.1  # rad; below, Exp uses the Taylor series of cos(θ/2) and sin(θ/2)/θ (error < 1e-16)


def _exp(phi: Array) -> Array:
    """Rotation vectors (3, N) -> unit quaternions (4, N) (as quat.from_rotvec)."""
    theta2 = np.einsum("in,in->n", phi, phi)
    out = np.empty((4, phi.shape[1]))
    # Gyro steps and solver updates are almost all small: polynomials instead of sqrt, sin and cos.
    out[0] = 1.0 - theta2 * (1 / 8 - theta2 * (1 / 384 - theta2 * (1 / 46080 - theta2 * (1 / 10321920))))
    k = 0.5 - theta2 * (1 / 48 - theta2 * (1 / 3840 - theta2 * (1 / 645120 - theta2 * (1 / 371589120))))
    big = theta2 >= _EXP_SERIES_BELOW**2
    if np.any(big):
        theta = np.sqrt(theta2[big])
        out[0, big] = np.cos(0.5 * theta)
        k[big] = np.sin(0.5 * theta) / theta
    np.multiply(k, phi, out=out[1:])
    return out


_LOG_SERIES_BELOW = 0.03  # |v|/|w| below which Log uses the series of atan(x)/x (error < 1e-16)


def _log(q: Array) -> Array:
    """Unit quaternions (4, N) -> rotation vectors (3, N), angle in [0, π] (as quat.to_rotvec)."""
    w = q[0]
    v = q[1:]
    s2 = np.einsum("in,in->n", v, v)
    # Residual rotations are almost all tiny: 2 atan(x)/x / w with x = |v|/|w| from its series (no atan2).
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_w = 1.0 / w
        x2 = s2 * inv_w * inv_w
        k = (2.0 * inv_w) * (1.0 - x2 * (1 / 3 - x2 * (1 / 5 - x2 * (1 / 7 - x2 / 9))))
    big = ~(x2 < _LOG_SERIES_BELOW**2)
    if np.any(big):
        s = np.sqrt(s2[big])
        wb = w[big]
        aw = np.abs(wb)
        small = s < 1e-6
        safe = np.where(small, 1.0, s)
        kb = np.where(
            small, 2.0 / np.maximum(aw, 0.5) * (1.0 - s * s / 3.0), 2.0 * np.arctan2(safe, aw) / safe
        )
        k[big] = np.where(wb < 0.0, -kb, kb)
    return k * v


def _gravity(q: Array) -> Array:
    """R^T e_z for unit quaternions (4, N): (3, N)."""
    w, x, y, z = q
    return np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])


def _rotmat(q: Array) -> Array:
    w, x, y, z = q
    R = np.empty((3, 3, q.shape[1]))
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    R[0, 0] = 1 - 2 * (yy + zz)
    R[0, 1] = 2 * (xy - wz)
    R[0, 2] = 2 * (xz + wy)
    R[1, 0] = 2 * (xy + wz)
    R[1, 1] = 1 - 2 * (xx + zz)
    R[1, 2] = 2 * (yz - wx)
    R[2, 0] = 2 * (xz - wy)
    R[2, 1] = 2 * (yz + wx)
    R[2, 2] = 1 - 2 * (xx + yy)
    return R


def _cross(a: Array, b: Array) -> Array:
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _matmul(a: Array, b: Array) -> Array:
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
    return out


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


def _phi(p: _Problem, b: Array | None) -> Array:
    rate = p.omega_c[:, :-1]
    if b is not None:
        rate = rate - (b[:, None] if b.ndim == 1 else b[:, :-1])
    phi = rate * p.dt
    if not p.gyro_valid.all():
        phi[:, ~p.gyro_valid] = 0.0
    return phi


def evaluate(p: _Problem, q: Array, b: Array | None) -> _Eval:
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
            st = step[:, lo:hi] = _exp(phi[:, lo:hi])
        ec = e[:, lo:hi] = _log(_qconj_mul(q[:, lo + 1 : hi + 1], _qmul(q[:, lo:hi], st)))
        cost += 0.5 * float(np.einsum("n,in,in->", p.w_gyro[lo:hi], ec, ec))
    if b is None:
        p.step_cache = step
    g_body = np.empty((3, T))
    r = np.empty((3, T))
    irls = np.ones(T)
    for lo in range(0, T, _CHUNK):
        hi = min(lo + _CHUNK, T)
        g = g_body[:, lo:hi] = _gravity(q[:, lo:hi])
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


def _rest_terms(p: _Problem, b: Array) -> tuple[Array, Any]:
    """Gradient and (isotropic) Hessian of ½ Σ w_rest |ω_t - b|² with respect to the bias.

    Returns (3,) and a float for a constant bias, (3, T) and (T,) for a random walk; zeros without rest.
    """
    if p.w_rest is None:
        return (np.zeros(3), 0.0) if b.ndim == 1 else (np.zeros_like(b), np.zeros(b.shape[1]))
    if b.ndim == 1:
        return -np.einsum("in,n->i", p.omega_c - b[:, None], p.w_rest), float(np.sum(p.w_rest))
    return -(p.omega_c - b) * p.w_rest, p.w_rest


def _step_matrix(p: _Problem, ev: _Eval, b: Array | None) -> Array:
    """Exp(φ_t) as (3, 3, T-1) matrices (cached when there is no bias state)."""
    if b is not None:
        return _rotmat(ev.step)
    if p.rot_cache is None:
        p.rot_cache = _rotmat(ev.step)
    return p.rot_cache


def _gradient_only(
    p: _Problem, ev: _Eval, b: Array | None
) -> tuple[Array, Array, Array, Array | None, Array | None]:
    """The gradient part of :func:`linearize` (same formulas, no normal-matrix blocks; in chunks)."""
    T = ev.r.shape[1]
    grad = np.zeros((3, T))
    g_t = np.empty((3, T - 1))  # bias gradient per gyro residual
    R_all = None if b is not None else _step_matrix(p, ev, b)
    for lo in range(0, T - 1, _CHUNK):
        hi = min(lo + _CHUNK, T - 1)
        e = ev.e[:, lo:hi]
        R = R_all[:, :, lo:hi] if R_all is not None else _rotmat(ev.step[:, lo:hi])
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
        Jte = (1.0 - b_c * p2) * e + a_c * _cross(phi, e) + b_c * phi * np.einsum("in,in->n", phi, e)
        g_t[:, lo:hi] = -wdt * Jte
    for lo in range(0, T, _CHUNK):
        hi = min(lo + _CHUNK, T)
        grad[:, lo:hi] += (p.w_acc[lo:hi] * ev.irls[lo:hi]) * _cross(ev.g_body[:, lo:hi], ev.r[:, lo:hi])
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
    p: _Problem,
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


def _gravity_chunk(p: _Problem, ev: _Eval, lo: int, hi: int, A: Array, grad: Array) -> None:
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
    p: _Problem, ev: _Eval, b: Array | None, hessian: bool = True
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
        R = R_all[:, :, lo:hi] if R_all is not None else _rotmat(ev.step[:, lo:hi])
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


def initial_bias_state(p: _Problem, T: int) -> Array | None:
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
        qc = _qmul(q[:, lo:hi], _exp(dx[:3, lo:hi]))
        qc /= np.sqrt(np.einsum("in,in->n", qc, qc))
        q_new[:, lo:hi] = qc
    if dx.shape[0] == 6:
        assert b is not None
        return q_new, b + dx[3:]
    if b is None:
        return q_new, None
    assert db is not None
    return q_new, b + db


def levenberg_marquardt(
    p: _Problem,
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
    return {
        "q_world_body": np.ascontiguousarray(q.T),
        "bias_rad_s": bias_output(b),
        "cost_history": np.asarray(history),
        "iterations": it,
        "gradient_norm": gnorm,
        "seconds": seconds,
        "converged": converged,
        "message": message,
    }
