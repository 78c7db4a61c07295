"""What the Gauss-Newton solvers minimise for one recording: residual weights, masks, priors and the start.

:func:`build_problem` turns the samples and :class:`~orientrack.trajectory.options.SolverOptions` into a
:class:`Problem` (the weights of every residual of :mod:`orientrack.trajectory.gauss_newton`, the q_0 prior, the
bias model and its starting value) and the initial trajectory (gyro integration from the accelerometer's tilt).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from orientrack import quat
from orientrack.calibration import moving_average
from orientrack.trajectory.cost import gravity_direction_to_quat
from orientrack.trajectory.integrate import integrate_gyro
from orientrack.trajectory.kernels import rotmat
from orientrack.trajectory.options import SolverOptions
from orientrack.trajectory.rest import detect_rest

Array = NDArray[np.float64]


@dataclass
class Problem:
    """One recording's weighted least-squares problem: the samples, every residual's weight, the priors and the
    bias model (fields commented with their shapes; per-sample weights are 1/σ², 0 where a residual is skipped).
    Mutable only for the caches the solvers fill on first use."""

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


SCALE_WINDOW_S = 1.0  # the scale term uses the rate averaged over this window (vibration averages out)
_ACC_LOCAL_WINDOW_S = 0.2  # window of the local accelerometer spread


def moving_average_s(x: Array, dt: Array, window_s: float) -> Array:
    """Centred moving average of (N, 3) rates over about ``window_s`` (edges use the samples available)."""
    return moving_average(x, max(1, int(round(window_s / float(np.median(dt))))))


def local_spread(x: Array, dt: Array, window_s: float) -> Array:
    """(T,) RMS deviation of (T, 3) samples from their centred moving average, averaged over ``window_s``."""
    mean = np.concatenate([moving_average_s(x[:-1], dt, window_s), x[-1:]])
    dev2 = np.sum((x - mean) ** 2, axis=-1)
    return np.sqrt(np.concatenate([moving_average_s(dev2[:-1, None], dt, window_s)[:, 0], dev2[-1:]]))


_BIAS_WINDOWS_S = (2.0, 20.0)  # windows of the gravity-based initial bias estimate, one round each
_BIAS_FIRST_ROUNDS_SAMPLES = 200_000
_BIAS_WINDOWS_PER_WINDOW = 8  # overlapping windows: a new one starts every window / 8
_BIAS_INIT_ROUNDS = 3  # Cauchy IRLS rounds of that estimate
_BIAS_INIT_MAX_RAD_S = 0.5  # larger estimates are not trusted (start from zero instead)


def bias_from_gravity(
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
    R = rotmat(np.ascontiguousarray(q_gyro.T))  # (3, 3, T)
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
) -> tuple[Problem, Array, int, int]:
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
        problem = Problem(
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
        rate_norm = np.linalg.norm(moving_average_s(omega_eff[:-1], dt, SCALE_WINDOW_S), axis=-1)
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
        var = var + (options.acc_local_std_factor * local_spread(acc_safe, dt, _ACC_LOCAL_WINDOW_S)) ** 2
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
    problem = Problem(
        w_rest=w_rest,
        dt=dt, omega=omega_eff, gyro_valid=gyro_ok, w_gyro=w_gyro, acc=acc_unit, w_acc=w_acc,
        loss=options.robust_loss, loss_scale=options.robust_scale, fix_q0=False, q_ref=q_ref, prior_info=info,
        bias=bias, bias_info=1.0 / options.bias_prior_rad_s**2, w_rw=w_rw,
    )  # fmt: skip
    # Start the bias at the mean rate over rest samples (when there are any): the initial trajectory is then
    # integrated with corrected rates, far closer to the optimum than with b = 0 (fewer iterations).
    # Without rest samples, estimate it from how the measured gravity direction turns relative to the
    # integrated gyro (:func:`bias_from_gravity`): a bias that starts far off otherwise costs many iterations.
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
            b_est = b_est + bias_from_gravity(
                dt[: m - 1], gyro_ok[: m - 1], acc_unit[:m], w_acc[:m], q_gyro, problem.bias_info, window_s
            )
        problem.b_init = b_est
    start_rates = omega_eff - problem.b_init
    start_rates[:-1][~gyro_ok] = 0.0
    q_init = integrate_gyro(t_s, start_rates, q0=q_ref, dropout_mask=None)
    return problem, q_init, n_gyro_skip, n_acc_skip
