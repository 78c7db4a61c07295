"""A reference aligned to the IMU from one recording: the clock offset and the body rotation, from the rates.

Motion capture of one's own rig usually runs on its own clock and tracks a marker frame, not the IMU's axes. Both
differences are constant and show in the data: over a short window the reference's rotation increment φ_ref
(truth body frame) equals the integrated gyro over the same stretch of time, turned by the body rotation,

    ∫_{t_a - o}^{t_b - o} ω_body dt  ≈  R_body_truth φ_ref(t_a, t_b),

with o the truth clock minus the IMU clock. The increment's length does not depend on R_body_truth, so the clock
offset is found first from the lengths (a grid over ±search_s around a start, then a bounded refinement), then
R_body_truth by orthogonal Procrustes (Kabsch) on the increments, and the offset refined once more on the full
vectors. Windows with a gyro dropout, a missing or glitching reference frame are left out, and the fits are
Huber-weighted. Optionally (``estimate_bias``, what ``track --align-truth`` uses) a constant gyro bias b is fitted
beside R_body_truth, ∫ω dt ≈ R φ_ref + b (t_b - t_a): a log in rad/s may still carry one, and Procrustes alone turns
R to absorb it (ECE276A set 9 as a CSV log, 0.1 rad/s added on every axis: a 14.9° body rotation, GN's tilt error
3.2 -> 15.2°; set 3 0.6 -> 1.25°; with the bias fitted, 3.2° and 0.6° as without the added bias).

The start is 0 (clocks already close) or, for clocks with nothing in common (another epoch),
:func:`align_truth_from_any_clock`: a fit around each of :func:`coarse_clock_offsets`' candidates (the peaks of the
correlation of the two rotation-rate magnitudes, and 0 where the time spans overlap), the one that explains the gyro
best kept, and refused when even that one leaves most of the gyro's turns unexplained.

This uses the recording's own reference, so what it gives is an evaluation-time alignment (like the heading
offset the scores remove), not a calibration of the IMU: scores after it measure the estimator, not the rig.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar
from scipy.signal import correlate, correlation_lags

from orientrack import so3
from orientrack.calibration import check_imu_samples
from orientrack.data import GroundTruth, ImuSamples
from orientrack.errors import OrientrackError
from orientrack.truth_check import finite_frames, truth_without_glitches

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TruthAlignment:
    """The reference's clock offset and body rotation, fitted on one recording.

    Attributes:
        clock_offset_s: truth clock minus IMU clock, s (the truth frame of IMU time t is at t + offset).
        R_body_truth: (3, 3) truth-body -> IMU-body rotation (what :func:`orientrack.evaluate.score_trajectory`
            takes).
        rate_residual_rad_s: RMS over the windows used of |∫ω - R φ_ref - b L| / window length L, rad/s.
        relative_residual: RMS |∫ω - R φ_ref - b L| over RMS |∫ω|: the share of the gyro's turns the fit leaves
            unexplained (about 0.1 where the reference follows the gyro; near 1 or more for a wrong fit, and for a
            gyro at rest beside a moving reference).
        windows: windows used.
        gyro_bias_rad_s: (3,) the constant gyro bias b fitted beside the rotation, or None (not fitted: b = 0).
    """

    clock_offset_s: float
    R_body_truth: Array
    rate_residual_rad_s: float
    windows: int
    gyro_bias_rad_s: Array | None = None
    relative_residual: float = float("nan")

    def to_dict(self) -> dict:
        """JSON-ready, with the body rotation's angle in degrees."""
        return {
            "clock_offset_s": self.clock_offset_s,
            "R_body_truth": np.asarray(self.R_body_truth).tolist(),
            "body_rotation_deg": float(np.degrees(so3.angle(self.R_body_truth))),
            "rate_residual_rad_s": self.rate_residual_rad_s,
            "relative_residual": self.relative_residual,
            "windows": self.windows,
            "gyro_bias_rad_s": None
            if self.gyro_bias_rad_s is None
            else np.asarray(self.gyro_bias_rad_s).tolist(),
        }


@dataclass(frozen=True)
class Windows:
    """Rotation increments of a reference over short windows, beside the integrated rate they are compared with.

    What this module and the count calibration (:mod:`orientrack.calibration_fit`) fit on. The rate may be in
    rad/s or in ADC counts.
    """

    t_a: Array  # (W,) window starts, truth clock
    t_b: Array  # (W,) window ends
    phi: Array  # (W, 3) reference increments, rad, truth body frame
    t_imu: Array  # (N,)
    cum_rate: Array  # (N, 3) ∫ rate dt at the IMU samples
    cum_drop: Array  # (N,) ∫ dropout indicator dt

    def pairs(self, offset_s: float) -> tuple[Array, Array, Array]:
        """(integrated rate (K, 3), reference increments (K, 3), window lengths (K,)) of the windows inside the
        IMU recording and free of dropouts, at this clock offset (truth clock minus IMU clock, s)."""
        ta, tb = self.t_a - offset_s, self.t_b - offset_s
        inside = (ta >= self.t_imu[0]) & (tb <= self.t_imu[-1])
        clean = np.interp(tb, self.t_imu, self.cum_drop) - np.interp(ta, self.t_imu, self.cum_drop) <= 0.0
        use = inside & clean
        X = _at(tb[use], self.t_imu, self.cum_rate) - _at(ta[use], self.t_imu, self.cum_rate)
        return X, self.phi[use], (self.t_b - self.t_a)[use]


def integrated(t: Array, x: Array, timing: str = "forward") -> Array:
    """∫ x dt at the samples, x_k held over [t_k, t_{k+1}] ("forward") or over [t_{k-1}, t_k] ("backward").

    Args:
        t: (N,) times, s.
        x: (N, ...) values.
        timing: "forward" or "backward".
    Returns:
        (N, ...), 0 at the first sample.
    """
    dt = np.diff(t).reshape((-1,) + (1,) * (x.ndim - 1))
    held = x[:-1] if timing == "forward" else x[1:]
    out = np.zeros((t.shape[0],) + x.shape[1:])
    out[1:] = np.cumsum(held * dt, axis=0)
    return out


def reference_increments(
    t_s: Array, R_world_body: Array, window_s: float, stride_s: float
) -> tuple[Array, Array, Array]:
    """A reference's rotation increments over windows of about window_s, one starting every stride_s.

    Args:
        t_s: (M,) frame times, s.
        R_world_body: (M, 3, 3) frames (NaN: missing; a window with a missing end is left out).
        window_s, stride_s: rounded to whole frames (at least one).
    Returns:
        (W,) window starts, (W,) ends, (W, 3) increments Log(R_a^T R_b), rad, in the reference's body frame.
    """
    period = float(np.median(np.diff(t_s)))
    if not period > 0:
        raise OrientrackError(f"expected increasing reference times, got median step {period}")
    L = max(int(round(window_s / period)), 1)
    step = max(int(round(stride_s / period)), 1)
    ia = np.arange(0, t_s.shape[0] - L, step)
    ib = ia + L
    ok = finite_frames(R_world_body)
    keep = ok[ia] & ok[ib]
    ia, ib = ia[keep], ib[keep]
    return t_s[ia], t_s[ib], so3.log(np.swapaxes(R_world_body[ia], -1, -2) @ R_world_body[ib])


def _windows(
    imu: ImuSamples,
    truth: GroundTruth,
    dropout_mask: ArrayLike | None,
    window_s: float,
    stride_s: float,
    gyro_timing: str,
) -> Windows:
    t, omega, _ = check_imu_samples(imu)
    if t.shape[0] < 3:
        raise OrientrackError(f"expected at least 3 IMU samples to align the truth, got {t.shape[0]}")
    drop = np.zeros(t.shape[0], bool) if dropout_mask is None else np.asarray(dropout_mask, dtype=bool)
    if drop.shape != t.shape:
        raise OrientrackError(f"expected dropout_mask of shape {t.shape}, got {drop.shape}")
    tv = np.asarray(truth.t_s, dtype=float)
    if tv.ndim != 1 or tv.shape[0] < 3:
        raise OrientrackError(f"expected at least 3 reference frames to align, got {tv.shape}")
    t_a, t_b, phi = reference_increments(tv, truth_without_glitches(truth).R_world_body, window_s, stride_s)
    return Windows(
        t_a=t_a,
        t_b=t_b,
        phi=phi,
        t_imu=t,
        cum_rate=integrated(t, omega, gyro_timing),
        cum_drop=integrated(t, drop.astype(float)),
    )


def _at(tq: Array, t: Array, c: Array) -> Array:
    return np.stack([np.interp(tq, t, c[:, j]) for j in range(c.shape[1])], axis=-1)


def huber_weights(r: Array, scale: float) -> Array:
    """IRLS weights of the Huber loss at ``scale``: 1 inside, scale / r beyond."""
    return np.where(r <= scale, 1.0, scale / np.maximum(r, 1e-300))


def huber_mean(r: Array) -> float:
    """Mean Huber loss of residual sizes r at 3 robust standard deviations (smooth in what moves r; inf for
    none): the cost both clock-offset searches minimise."""
    if r.size == 0:
        return np.inf
    c = 1.4826 * np.median(r) + 1e-9
    return float(np.mean(np.where(r <= 3 * c, 0.5 * r**2, 3 * c * (r - 1.5 * c))))


def robust_lstsq(D: Array, Y: Array, iterations: int = 8) -> tuple[Array, Array, Array]:
    """Huber-weighted least squares of Y ≈ D Θ (IRLS at 1.5 robust sigmas, rows past 6 of them rejected).

    Args:
        D: (K, P) design; Y: (K, Q) targets.
        iterations: reweighting passes.
    Returns:
        Θ (P, Q), residual norms (K,), final weights (K,) (0: rejected).
    """
    w = np.ones(D.shape[0])
    theta: NDArray[np.floating] = np.zeros((D.shape[1], Y.shape[1]))
    r = np.zeros(D.shape[0])
    for _ in range(iterations):
        sw = np.sqrt(w)[:, None]
        theta, *_ = np.linalg.lstsq(D * sw, Y * sw, rcond=None)
        r = np.linalg.norm(Y - D @ theta, axis=1)
        scale = 1.5 * 1.4826 * np.median(r) + 1e-9
        w = huber_weights(r, scale)
        w[r > 6.0 * scale] = 0.0  # hard rejection of reference glitches
    return np.asarray(theta, dtype=float), r, w


def window_increments(
    imu: ImuSamples,
    truth: GroundTruth,
    offset_s: float,
    *,
    dropout_mask: ArrayLike | None = None,
    window_s: float = 0.1,
    stride_s: float = 0.02,
    gyro_timing: str = "forward",
) -> tuple[Array, Array, Array]:
    """The compared pairs at one clock offset: what the fits here (and a rate calibration) work on.

    Args:
        imu, truth, dropout_mask, window_s, stride_s, gyro_timing: as :func:`align_truth_to_imu`.
        offset_s: truth clock minus IMU clock, s.
    Returns:
        (K, 3) integrated gyro over each window (IMU body frame, rad), (K, 3) the reference's increment over it
        (truth body frame, rad), (K,) window lengths, s; windows inside the recording and free of dropouts.
    """
    return _windows(imu, truth, dropout_mask, window_s, stride_s, gyro_timing).pairs(offset_s)


def _length_cost(w: Windows, offset_s: float) -> float:
    X, Y, _ = w.pairs(offset_s)
    return huber_mean(np.abs(np.linalg.norm(X, axis=1) - np.linalg.norm(Y, axis=1)))


def _vector_cost(w: Windows, offset_s: float, R: Array, b: Array | None = None) -> float:
    X, Y, lengths = w.pairs(offset_s)
    if b is not None:
        X = X - lengths[:, None] * b
    return huber_mean(np.linalg.norm(X - Y @ R.T, axis=1))


def _refine(cost, lo: float, hi: float, best: float, best_cost: float) -> float:  # noqa: ANN001
    res = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-5})
    return float(res.x) if res.fun <= best_cost else best


def _procrustes(X: Array, Y: Array, iterations: int = 5) -> Array:
    """The rotation R minimising the Huber-weighted Σ |X_i - R Y_i|² (Kabsch: the rotation nearest Σ w X Y^T)."""
    w = np.ones(X.shape[0])
    R = np.eye(3)
    for _ in range(iterations):
        R = so3.project_to_so3((X * w[:, None]).T @ Y)
        r = np.linalg.norm(X - Y @ R.T, axis=1)
        w = huber_weights(r, 1.5 * 1.4826 * np.median(r) + 1e-9)
    return R


def _procrustes_bias(X: Array, Y: Array, lengths: Array, iterations: int = 10) -> tuple[Array, Array]:
    """R and b minimising the Huber-weighted Σ |X_i - R Y_i - b L_i|²: Kabsch on X - b L, and b the weighted
    least-squares rate of what R leaves, in turn (from b = 0, R = I).

    Returns:
        R (3, 3), b (3,).
    """
    w = np.ones(X.shape[0])
    R, b = np.eye(3), np.zeros(3)
    L = lengths[:, None]
    for _ in range(iterations):
        R = so3.project_to_so3(((X - L * b) * w[:, None]).T @ Y)
        left = X - Y @ R.T
        b = (w[:, None] * L * left).sum(axis=0) / max(float(np.sum(w * lengths**2)), 1e-300)
        r = np.linalg.norm(left - L * b, axis=1)
        w = huber_weights(r, 1.5 * 1.4826 * np.median(r) + 1e-9)
    return R, b


def _rate_norm_on_grid(t: Array, rate: Array, t0: float, n: int, dt: float) -> Array:
    """|rate| resampled on t0 + k dt (k < n), mean removed; NaN samples and gaps count as the mean (zero)."""
    good = np.isfinite(rate)
    grid = t0 + dt * np.arange(n)
    out = np.interp(grid, t[good], rate[good]) if good.sum() >= 2 else np.zeros(n)
    out -= out.mean()
    return out


MIN_OVERLAP_FRACTION = 0.5
"""A lag of :func:`coarse_clock_offset` must overlap the shorter signal by at least this fraction."""


def _normalised_correlation(b: Array, a: Array) -> Array:
    """Pearson correlation of ``a`` with ``b`` shifted by every lag of ``correlate(b, a, "full")``, over their
    overlap only (each overlap's own means and spreads); NaN where the overlap is under
    :data:`MIN_OVERLAP_FRACTION` of the shorter signal or either part is constant.

    The plain correlation sum favours the lags that put ``a`` on the reference's most energetic stretch: a short
    log against a long reference locked onto the wrong motion (10 s of an ECE276A set: offsets 0.7-19 s off).
    """
    ones_a, ones_b = np.ones_like(a), np.ones_like(b)

    def c(x: Array, y: Array) -> Array:
        return np.asarray(correlate(x, y, mode="full", method="fft"))

    n = np.rint(c(ones_b, ones_a))
    s_a, s_aa = c(ones_b, a), c(ones_b, a * a)
    s_b, s_bb = c(b, ones_a), c(b * b, ones_a)
    s_ab = c(b, a)
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = s_ab - s_a * s_b / n
        var = (s_aa - s_a**2 / n) * (s_bb - s_b**2 / n)
        r = cov / np.sqrt(var)
    scale = max(float(np.sum(a * a)), float(np.sum(b * b)), 1e-300)
    bad = (n < MIN_OVERLAP_FRACTION * min(a.size, b.size)) | ~(var > 1e-12 * scale**2)
    r[bad] = np.nan
    return r


MAX_GRID_POINTS = 10_000_000
"""The most resampling steps :func:`coarse_clock_offsets` gives one signal (28 h at 10 ms)."""


def _within_grid(t: Array, x: Array, dt_s: float, what: str) -> tuple[Array, Array]:
    """``(t, x)`` whole, or, when their span would take over :data:`MAX_GRID_POINTS` steps of ``dt_s`` (a stray
    stamp: a message with an unset time, 0, among unix-epoch ones), their longest stretch without a gap of over a
    minute; refused when even that is too long."""
    if (t[-1] - t[0]) / dt_s < MAX_GRID_POINTS:
        return t, x
    cut = np.flatnonzero(np.diff(t) > 60.0) + 1
    starts, ends = np.r_[0, cut], np.r_[cut, t.size]
    k = int(np.argmax(t[ends - 1] - t[starts]))
    t2, x2 = t[starts[k] : ends[k]], x[starts[k] : ends[k]]
    if t2.size < 3 or (t2[-1] - t2[0]) / dt_s >= MAX_GRID_POINTS:
        raise OrientrackError(
            f"expected the {what} times to span under {MAX_GRID_POINTS * dt_s / 3600:.0f} h to align the clocks, "
            f"got {t[0]:.6g}..{t[-1]:.6g} s"
        )
    return t2, x2


def coarse_clock_offset(
    imu: ImuSamples, truth: GroundTruth, *, dropout_mask: ArrayLike | None = None, dt_s: float = 0.01
) -> float:
    """The truth-minus-IMU clock offset to within a few dt_s, whatever the two clocks' epochs: the lag that best
    correlates the gyro's rate magnitude with the reference's (both are independent of the body rotation;
    :func:`coarse_clock_offsets`' first).

    Args:
        imu: calibrated samples.
        truth: the reference, on its own clock (NaN frames allowed).
        dropout_mask: (N,) bool, gyro dropouts (their rates count as unknown).
        dt_s: resampling step, s.
    Returns:
        Offset in s.
    """
    return coarse_clock_offsets(imu, truth, dropout_mask=dropout_mask, dt_s=dt_s, count=1)[0]


def coarse_clock_offsets(
    imu: ImuSamples,
    truth: GroundTruth,
    *,
    dropout_mask: ArrayLike | None = None,
    dt_s: float = 0.01,
    count: int = 5,
    min_separation_s: float = 1.0,
) -> list[float]:
    """Candidate truth-minus-IMU clock offsets, best first: the peaks of the correlation of the gyro's rate
    magnitude with the reference's over every lag (Pearson, over each lag's overlap, which must cover half the
    shorter signal), at least ``min_separation_s`` apart. A short log against a long reference can correlate
    best at the wrong lag; :func:`align_truth_from_any_clock` tries each candidate.

    Args:
        imu: calibrated samples.
        truth: the reference, on its own clock (NaN frames allowed).
        dropout_mask: (N,) bool, gyro dropouts (their rates count as unknown).
        dt_s: resampling step, s.
        count: at most this many candidates.
        min_separation_s: the least distance between two candidates, s.
    Returns:
        Offsets in s (at least one).
    """
    t, omega, _ = check_imu_samples(imu)
    rate_imu = np.linalg.norm(omega, axis=1)
    if dropout_mask is not None:
        rate_imu = np.where(np.asarray(dropout_mask, dtype=bool), np.nan, rate_imu)
    tv = np.asarray(truth.t_s, dtype=float)
    R = truth_without_glitches(truth).R_world_body
    if tv.shape[0] < 3 or t.shape[0] < 3:
        raise OrientrackError("expected at least 3 IMU samples and 3 reference frames to align the clocks")
    ok = finite_frames(R)
    # The reference's rate over a baseline of m frames spanning about 2 dt_s: motion capture stamps jitter (the
    # ECE276A VICON stamps some frames 15 us apart), and a rate over one frame pair with a near-duplicate stamp
    # is a spike of hundreds of rad/s that decides the correlation; pairs spanning under half their nominal
    # time are dropped.
    dv = np.diff(tv)
    frame_s = float(np.median(dv[dv > 0])) if np.any(dv > 0) else dt_s
    m = int(min(max(1, round(2 * dt_s / frame_s)), tv.shape[0] - 1))
    span = tv[m:] - tv[:-m]
    step = np.full(tv.shape[0] - m, np.nan)
    pair = ok[:-m] & ok[m:] & (span > 0.5 * m * frame_s)
    step[pair] = so3.angle(np.swapaxes(R[:-m][pair], -1, -2) @ R[m:][pair]) / span[pair]
    t_mid = 0.5 * (tv[:-m] + tv[m:])
    t, rate_imu = _within_grid(t, rate_imu, dt_s, "IMU")
    t_mid, step = _within_grid(t_mid, step, dt_s, "reference")
    n_imu = int((t[-1] - t[0]) / dt_s) + 1
    n_ref = int((t_mid[-1] - t_mid[0]) / dt_s) + 1
    a = _rate_norm_on_grid(t, rate_imu, t[0], n_imu, dt_s)
    b = _rate_norm_on_grid(t_mid, step, t_mid[0], n_ref, dt_s)
    corr = _normalised_correlation(b, a)
    lags = correlation_lags(b.size, a.size, mode="full")  # b[k + lag] ~ a[k]
    if not np.any(np.isfinite(corr)):
        peaks = [int(np.argmin(np.abs(lags)))]
    else:
        # Local maxima, best first, at least min_separation_s apart.
        c = np.where(np.isfinite(corr), corr, -np.inf)
        is_peak = np.r_[c[0] > c[1], (c[1:-1] >= c[:-2]) & (c[1:-1] > c[2:]), c[-1] > c[-2]] & np.isfinite(
            corr
        )
        order = np.flatnonzero(is_peak)[np.argsort(-c[is_peak], kind="stable")]
        gap = max(1, int(round(min_separation_s / dt_s)))
        peaks = []
        for k in order.tolist():
            if all(abs(k - j) >= gap for j in peaks):
                peaks.append(k)
            if len(peaks) == count:
                break
    offsets = []
    for k in peaks:
        lag = float(lags[k])
        if 0 < k < corr.size - 1 and np.all(np.isfinite(corr[k - 1 : k + 2])):
            # The parabola through the peak and its neighbours: a fraction of dt_s.
            c0, c1, c2 = corr[k - 1], corr[k], corr[k + 1]
            curvature = c0 - 2.0 * c1 + c2
            if curvature < 0:
                lag += float(np.clip(0.5 * (c0 - c2) / curvature, -0.5, 0.5))
        # b sample k + lag is at t_mid[0] + (k + lag) dt, matching the IMU at t[0] + k dt: offset = difference.
        offsets.append(float(t_mid[0] + lag * dt_s - t[0]))
    return offsets


def align_truth_to_imu(
    imu: ImuSamples,
    truth: GroundTruth,
    *,
    dropout_mask: ArrayLike | None = None,
    window_s: float = 0.1,
    stride_s: float = 0.02,
    search_s: float = 1.0,
    center_s: float = 0.0,
    gyro_timing: str = "forward",
    estimate_bias: bool = False,
) -> TruthAlignment:
    """Fit the reference's clock offset and body rotation to the gyro (see the module docstring).

    Args:
        imu: calibrated samples.
        truth: the reference, on its own clock and in its own body frame (NaN frames allowed).
        dropout_mask: (N,) bool, gyro dropouts (left out).
        window_s: length of the rotation increments compared, s (rounded to whole reference frames).
        stride_s: spacing of the window starts, s.
        search_s: the clock offset is searched in center_s ± search_s, s.
        center_s: the middle of the search (0: the clocks are close; else e.g. :func:`coarse_clock_offset`).
        gyro_timing: "forward" (ω_k over [t_k, t_{k+1}], the solvers' default) or "backward".
        estimate_bias: also fit a constant gyro bias beside the rotation (for rates that may carry one).
    Returns:
        TruthAlignment.
    Raises:
        OrientrackError: bad shapes or too few usable windows (no overlap in time, or no motion).
    """
    if gyro_timing not in ("forward", "backward"):
        raise OrientrackError(f"expected gyro_timing 'forward' or 'backward', got {gyro_timing!r}")
    if not (window_s > 0 and stride_s > 0 and search_s >= 0):
        raise OrientrackError(
            f"expected window_s > 0, stride_s > 0, search_s >= 0, got {window_s}, {stride_s}, {search_s}"
        )
    w = _windows(imu, truth, dropout_mask, window_s, stride_s, gyro_timing)
    step = 0.005
    grid = center_s + np.arange(-search_s, search_s + 1e-12, step)
    costs = np.array([_length_cost(w, o) for o in grid])
    if not np.any(np.isfinite(costs)):
        raise OrientrackError(
            f"expected the reference to overlap the IMU within {center_s:+.3f} ± {search_s} s, got no common window"
        )
    k = int(np.nanargmin(costs))
    offset = _refine(lambda o: _length_cost(w, o), grid[k] - step, grid[k] + step, float(grid[k]), costs[k])
    X, Y, lengths = w.pairs(offset)
    if X.shape[0] < 12:
        raise OrientrackError(
            f"expected at least 12 usable windows to fit the body rotation, got {X.shape[0]}"
        )
    if estimate_bias:
        R, b = _procrustes_bias(X, Y, lengths)
    else:
        R, b = _procrustes(X, Y), None
    offset = _refine(
        lambda o: _vector_cost(w, o, R, b),
        offset - step,
        offset + step,
        offset,
        _vector_cost(w, offset, R, b),
    )
    X, Y, lengths = w.pairs(offset)
    # The gyro's own turns, before any bias is taken off: a bias fitted to a log at rest can be as large as the
    # reference's motion, and measured against what is left after it, a wrong fit would look small.
    turns = float(np.sqrt(np.mean(np.sum(X**2, axis=1))))
    if estimate_bias:
        R, b = _procrustes_bias(X, Y, lengths)
        X = X - lengths[:, None] * b
    else:
        R = _procrustes(X, Y)
    miss = np.linalg.norm(X - Y @ R.T, axis=1)
    rate = miss / lengths
    relative = float(np.sqrt(np.mean(miss**2)) / max(turns, 1e-300))
    return TruthAlignment(
        clock_offset_s=float(offset),
        R_body_truth=R,
        rate_residual_rad_s=float(np.sqrt(np.mean(rate**2))),
        windows=int(X.shape[0]),
        gyro_bias_rad_s=b,
        relative_residual=relative,
    )


MAX_RELATIVE_RESIDUAL = 0.35
"""An alignment that leaves more than this share of the gyro's turns unexplained
(:attr:`TruthAlignment.relative_residual`) is no alignment: the reference does not follow the gyro there. ECE276A
sets 1-9 as CSV logs with their VICON as reference CSVs (gyro lock-ups masked), whole, cut to their first 10 s or to
20-35 s, on the VICON's epoch or 1000 s away: 0.04-0.24 at the right offset; 0.43-6.3 at wrong ones, and far more
for a log at rest. BROAD's trials: 0.01-0.04."""


def align_truth_from_any_clock(
    imu: ImuSamples,
    truth: GroundTruth,
    *,
    dropout_mask: ArrayLike | None = None,
    candidates: int = 5,
    search_s: float = 0.25,
    window_s: float = 0.1,
    stride_s: float = 0.02,
    gyro_timing: str = "forward",
    estimate_bias: bool = False,
) -> TruthAlignment:
    """:func:`align_truth_to_imu` for a reference on a clock of any epoch: a fine fit around each of
    :func:`coarse_clock_offsets`' candidates (and around 0 where the two time spans overlap), the one that
    explains the gyro best kept.

    Args:
        imu, truth, dropout_mask, window_s, stride_s, gyro_timing, estimate_bias: as for
            :func:`align_truth_to_imu`.
        candidates: coarse offsets tried.
        search_s: the fine search around each, s.
    Returns:
        TruthAlignment, its relative residual at most :data:`MAX_RELATIVE_RESIDUAL`.
    Raises:
        OrientrackError: no candidate explains the gyro (the reference is of another recording or body, or the log
            holds too little motion to tell), or the fits fail.
    """
    starts = coarse_clock_offsets(imu, truth, dropout_mask=dropout_mask, count=candidates)
    t_imu, t_ref = np.asarray(imu.t_s, dtype=float), np.asarray(truth.t_s, dtype=float)
    shared = t_ref.size and t_imu.size and np.nanmin(t_ref) < t_imu[-1] and np.nanmax(t_ref) > t_imu[0]
    if shared and all(abs(o) > search_s for o in starts):
        starts.append(0.0)  # clocks of one epoch (a shared time base): the offset is small
    best: TruthAlignment | None = None
    errors = []
    for center in starts:
        try:
            fit = align_truth_to_imu(
                imu,
                truth,
                dropout_mask=dropout_mask,
                center_s=center,
                search_s=search_s,
                window_s=window_s,
                stride_s=stride_s,
                gyro_timing=gyro_timing,
                estimate_bias=estimate_bias,
            )
        except OrientrackError as exc:
            errors.append(str(exc))
            continue
        if best is None or fit.relative_residual < best.relative_residual:
            best = fit
    if best is None:
        raise OrientrackError(f"expected the truth to align with the gyro at some clock offset: {errors[0]}")
    if not best.relative_residual <= MAX_RELATIVE_RESIDUAL:
        tried = ", ".join(f"{o:+.3f}" for o in starts)
        raise OrientrackError(
            f"expected the truth to follow the gyro at some clock offset, got none that does: the best fit (offset "
            f"{best.clock_offset_s:+.3f} s of those near {tried} s) leaves {best.relative_residual:.0%} of the gyro's "
            f"turns unexplained (a match leaves about 10 %; over {MAX_RELATIVE_RESIDUAL:.0%}: no alignment). Is the "
            "truth of this recording and body, and does the log hold enough motion?"
        )
    return best
