"""Calibration learned from motion capture: gyro scale/misalignment, accelerometer scale and bias, clock offset
and the IMU-to-VICON body rotation, fitted jointly over several recordings.

Model (counts in, physical units out; b_w per recording from its static interval)::

    omega_imu_rad_s = G (w_counts - b_w)                         G: 3x3, rad/s per count, IMU body frame
    acc_imu_g       = s ⊙ (a_counts - b_a)                       s, b_a: per axis, shared by all recordings
    R_world_imu     = R_world_vicon(t + dt_clock) @ R_body_vicon.T
    acc_imu_g       ≈ R_body_vicon @ R_world_vicon^T @ up_vicon  at rest (up_vicon: world up in VICON world)

Gyro fit. VICON rotation increments over short windows (``window_s``, default 0.2 s) are compared with the
integral of the raw gyro counts over the same window on the IMU clock: log(R_v(t_k)^T R_v(t_k + W)) ≈
M ∫ (w - b_w) dt, with M = R_body_vicon^T G (the rate in VICON-body axes). The integral uses the same
zero-order hold as the solvers (sample k's rate holds over [t_k, t_k+1)), so it is exact and cheap (a
cumulative sum interpolated at the window ends). M is linear least squares with Huber IRLS (robust to VICON
glitches); the clock offset enters through the window ends and is found by a grid + Brent search; the two are
alternated. The linearisation (increment ≈ integral of the rate) neglects the commutator term of order
|ω W|² times the change of the rotation axis inside the window, which is small for 0.2 s windows.

Accelerometer and alignment fit. At samples where the body turns slowly (|ω| below ``still_rate_rad_s``) the
accelerometer reads gravity; s, b_a, R_body_vicon and the VICON world's up direction are fitted by robust
nonlinear least squares (scipy ``least_squares`` with a soft-L1 loss). Then G = R_body_vicon M.

Dropouts (:mod:`orientrack.dropouts`), NaN VICON frames and VICON glitches
(:func:`orientrack.truth_check.detect_truth_glitches`) are left out of every fit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from orientrack import so3
from orientrack.calibration import (
    Calibration,
    DatasheetParams,
    detect_static_interval,
    static_biases,
)
from orientrack.data import GroundTruth, RawImu
from orientrack.dropouts import detect_gyro_dropouts, dropout_mask
from orientrack.errors import OrientrackError
from orientrack.evaluate import truth_gap_limit_s
from orientrack.io.json_file import load_json_as, save_json
from orientrack.truth_align import (
    Windows,
    huber_mean,
    huber_weights,
    integrated,
    reference_increments,
    robust_lstsq,
)
from orientrack.truth_check import finite_frames, truth_without_glitches

Array = NDArray[np.float64]

_FORMAT = "orientrack.learned_calibration"
_VERSION = 1


@dataclass(frozen=True)
class LearnedCalibration:
    """A calibration learned from motion capture (see the module docstring for the model).

    Attributes:
        gyro_matrix_rad_s_per_count: (3, 3) G, counts -> IMU-body rad/s.
        acc_scale_g_per_count: (3,) per-axis accelerometer scale, g/count.
        acc_bias_counts: (3,) accelerometer zero-g level, counts (shared by all recordings).
        R_body_vicon: (3, 3) VICON-body -> IMU-body rotation: R_world_imu = R_world_vicon @ R_body_vicon.T;
            pass it as ``R_body_truth`` to :func:`orientrack.evaluate.score_trajectory`.
        clock_offset_s: VICON clock minus IMU clock, s, the median over the training recordings.
        clock_offsets_s: (K,) per-recording offsets, s.
        up_vicon_world: (3,) unit vector: world up (-gravity) in VICON world coordinates.
        gyro_residual_rms_rad_s: RMS of the window-increment residual divided by the window length, rad/s.
        gyro_residual_rms_per_recording_rad_s: (K,) the same per recording.
        acc_residual_rms_g: RMS gravity residual at the still samples, g.
        n_windows: gyro windows used (after outlier rejection); n_still: accelerometer samples used.
        sources: (K,) the training recordings' sources.
        window_s: gyro window length, s.
        datasheet_gyro_scale_rad_s_per_count: the datasheet gyro scale, for ratios.
        meta: free-form extra numbers (JSON-serialisable).
    """

    gyro_matrix_rad_s_per_count: Array
    acc_scale_g_per_count: Array
    acc_bias_counts: Array
    R_body_vicon: Array
    clock_offset_s: float
    clock_offsets_s: Array
    up_vicon_world: Array
    gyro_residual_rms_rad_s: float
    gyro_residual_rms_per_recording_rad_s: Array
    acc_residual_rms_g: float
    n_windows: int
    n_still: int
    sources: tuple[str, ...] = ()
    window_s: float = 0.2
    datasheet_gyro_scale_rad_s_per_count: float = DatasheetParams().gyro_scale_rad_s_per_count
    meta: dict = field(default_factory=dict)

    @property
    def R_body_truth(self) -> Array:
        """Alias of R_body_vicon under the name :func:`orientrack.evaluate.score_trajectory` uses."""
        return self.R_body_vicon

    @property
    def gyro_scale_ratio(self) -> Array:
        """(3,) column norms of G over the datasheet scale (per-axis sensitivity ratio, misalignment-free)."""
        return (
            np.linalg.norm(self.gyro_matrix_rad_s_per_count, axis=0)
            / self.datasheet_gyro_scale_rad_s_per_count
        )

    @property
    def acc_sensitivity_v_per_g(self) -> Array:
        """(3,) accelerometer sensitivity implied by the scale at the datasheet Vref/adc_max."""
        p = DatasheetParams()
        return p.vref_v / p.adc_max / np.asarray(self.acc_scale_g_per_count)

    def to_dict(self) -> dict:
        """JSON-serialisable dict (format tag and version included)."""

        def arr(x: ArrayLike) -> list:
            return np.asarray(x, dtype=float).tolist()

        return {
            "format": _FORMAT,
            "version": _VERSION,
            "gyro_matrix_rad_s_per_count": arr(self.gyro_matrix_rad_s_per_count),
            "acc_scale_g_per_count": arr(self.acc_scale_g_per_count),
            "acc_bias_counts": arr(self.acc_bias_counts),
            "R_body_vicon": arr(self.R_body_vicon),
            "clock_offset_s": float(self.clock_offset_s),
            "clock_offsets_s": arr(self.clock_offsets_s),
            "up_vicon_world": arr(self.up_vicon_world),
            "gyro_residual_rms_rad_s": float(self.gyro_residual_rms_rad_s),
            "gyro_residual_rms_per_recording_rad_s": arr(self.gyro_residual_rms_per_recording_rad_s),
            "acc_residual_rms_g": float(self.acc_residual_rms_g),
            "n_windows": int(self.n_windows),
            "n_still": int(self.n_still),
            "sources": list(self.sources),
            "window_s": float(self.window_s),
            "datasheet_gyro_scale_rad_s_per_count": float(self.datasheet_gyro_scale_rad_s_per_count),
            "gyro_scale_ratio": arr(self.gyro_scale_ratio),
            "acc_sensitivity_v_per_g": arr(self.acc_sensitivity_v_per_g),
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, d: dict) -> LearnedCalibration:
        """Inverse of :meth:`to_dict`; raises OrientrackError on a malformed dict."""
        if not isinstance(d, dict) or d.get("format") != _FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise OrientrackError(f"expected a learned calibration dict with format {_FORMAT!r}, got {got!r}")
        try:
            out = cls(
                gyro_matrix_rad_s_per_count=np.asarray(d["gyro_matrix_rad_s_per_count"], dtype=float),
                acc_scale_g_per_count=np.asarray(d["acc_scale_g_per_count"], dtype=float),
                acc_bias_counts=np.asarray(d["acc_bias_counts"], dtype=float),
                R_body_vicon=np.asarray(d["R_body_vicon"], dtype=float),
                clock_offset_s=float(d["clock_offset_s"]),
                clock_offsets_s=np.asarray(d.get("clock_offsets_s", []), dtype=float),
                up_vicon_world=np.asarray(d.get("up_vicon_world", [0.0, 0.0, 1.0]), dtype=float),
                gyro_residual_rms_rad_s=float(d.get("gyro_residual_rms_rad_s", float("nan"))),
                gyro_residual_rms_per_recording_rad_s=np.asarray(
                    d.get("gyro_residual_rms_per_recording_rad_s", []), dtype=float
                ),
                acc_residual_rms_g=float(d.get("acc_residual_rms_g", float("nan"))),
                n_windows=int(d.get("n_windows", 0)),
                n_still=int(d.get("n_still", 0)),
                sources=tuple(str(s) for s in d.get("sources", [])),
                window_s=float(d.get("window_s", 0.2)),
                datasheet_gyro_scale_rad_s_per_count=float(
                    d.get(
                        "datasheet_gyro_scale_rad_s_per_count", DatasheetParams().gyro_scale_rad_s_per_count
                    )
                ),
                meta=dict(d.get("meta", {})),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise OrientrackError(f"expected a complete learned calibration dict, got an error: {e}") from e
        shapes = {
            "gyro_matrix_rad_s_per_count": (out.gyro_matrix_rad_s_per_count.shape, (3, 3)),
            "acc_scale_g_per_count": (out.acc_scale_g_per_count.shape, (3,)),
            "acc_bias_counts": (out.acc_bias_counts.shape, (3,)),
            "R_body_vicon": (out.R_body_vicon.shape, (3, 3)),
        }
        for name, (got_shape, want) in shapes.items():
            if got_shape != want:
                raise OrientrackError(f"expected {name} of shape {want}, got {got_shape}")
        return out


def format_learned_calibration(cal: LearnedCalibration) -> str:
    """A printable table of a learned calibration: every fitted parameter and the fit residuals."""

    def vec(v: ArrayLike, fmt: str) -> str:
        return "[" + ", ".join(format(float(x), fmt) for x in np.ravel(v)) + "]"

    G = np.asarray(cal.gyro_matrix_rad_s_per_count)
    rows = [
        ("recordings", str(len(cal.sources))),
        ("gyro scale / datasheet", vec(cal.gyro_scale_ratio, ".4f")),
        ("gyro matrix row 1 (mrad/s/count)", vec(1e3 * G[0], "+.4f")),
        ("gyro matrix row 2 (mrad/s/count)", vec(1e3 * G[1], "+.4f")),
        ("gyro matrix row 3 (mrad/s/count)", vec(1e3 * G[2], "+.4f")),
        ("acc sensitivity (mV/g)", vec(1e3 * cal.acc_sensitivity_v_per_g, ".1f")),
        ("acc bias (counts)", vec(cal.acc_bias_counts, ".2f")),
        ("R_body_vicon rotvec (deg)", vec(np.degrees(so3.log(cal.R_body_vicon)), "+.3f")),
        ("clock offset (ms), median", f"{1e3 * cal.clock_offset_s:+.1f}"),
        ("clock offsets (ms)", vec(1e3 * np.asarray(cal.clock_offsets_s), "+.1f")),
        ("VICON world up", vec(cal.up_vicon_world, "+.5f")),
        ("gyro residual rms (rad/s)", f"{cal.gyro_residual_rms_rad_s:.4f} over {cal.n_windows} windows"),
        ("acc residual rms (g)", f"{cal.acc_residual_rms_g:.4f} over {cal.n_still} still samples"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


BUILTIN_CALIBRATIONS = {"ece276a": "ece276a.json"}
"""Calibrations shipped with the package, by name (``--calibration ece276a``): fitted by ``orientrack calibrate``
on all nine ECE276A train sets, for the test sets and for other recordings of the same rig. (The
leave-one-out benchmark never uses it: it refits on the other eight sets each time.)"""


def resolve_calibration_path(name_or_path: str | Path) -> Path:
    """A built-in calibration's file for its name, or the path itself.

    Args:
        name_or_path: a key of :data:`BUILTIN_CALIBRATIONS` or a JSON file path.
    Returns:
        The JSON file to load.
    """
    key = str(name_or_path)
    if key in BUILTIN_CALIBRATIONS and not Path(key).exists():
        return Path(__file__).parent / "calibrations" / BUILTIN_CALIBRATIONS[key]
    return Path(name_or_path)


def save_calibration(path: str | Path, cal: LearnedCalibration) -> None:
    """Write a learned calibration as JSON, through a temporary file and a rename (never half-written)."""
    save_json(path, cal.to_dict())


def load_calibration(path: str | Path) -> LearnedCalibration:
    """Read a learned calibration written by :func:`save_calibration`; OrientrackError names the file."""
    return load_json_as(path, "learned calibration", LearnedCalibration.from_dict)


# ----------------------------------------------------------------------------------------------------------
# Helpers


def regularize_times(t_s: ArrayLike) -> Array:
    """Replace jittery frame stamps by a robust straight line through them (frames at a constant rate).

    The ECE276A VICON stamps of sets 1-6 jitter by 3-5 ms rms (up to 25 ms late) around a steady 100 Hz grid;
    the frames themselves are regular. The line is fitted by least squares with iterative rejection of
    stamps more than 3 MADs away, and anchored at the median residual. It runs through the frames' numbers, which
    count the frames a gap in the stamps left out (:func:`frame_numbers`): a reference that drops the frames it
    lost instead of writing NaN ones keeps its times (numbered by position, every frame after the first gap was
    moved by the frames missing before it: ECE276A set 6 written so, GN's tilt error 0.83 -> 23 deg).

    Args:
        t_s: (M,) non-decreasing stamps, s (NaN stamps are ignored in the fit and replaced).
    Returns:
        (M,) regular stamps, s.
    """
    t = np.asarray(t_s, dtype=float)
    k = frame_numbers(t)
    ok = np.isfinite(t)
    if ok.sum() < 2:
        return t.copy()
    w = ok.copy()
    p = np.polyfit(k[w], t[w], 1)
    for _ in range(5):
        res = t - np.polyval(p, k)
        med = np.median(res[ok])
        mad = np.median(np.abs(res[ok] - med)) + 1e-6
        w = ok & (np.abs(res - med) < 3.0 * 1.4826 * mad)
        if w.sum() < 2:
            break
        p = np.polyfit(k[w], t[w], 1)
    res = t - np.polyval(p, k)
    return np.polyval(p, k) + np.median(res[ok])


def frame_numbers(t_s: ArrayLike) -> Array:
    """Each frame's number on a constant-rate grid: its position, plus the frames missing at every gap in the stamps.

    Consecutive stamps further apart than :func:`orientrack.evaluate.truth_gap_limit_s` (5 frame periods, at least
    50 ms; jitter stays below) are a gap of round(spacing / period) frames, the period being the median spacing;
    NaN stamps keep their place between their neighbours. Without a gap the numbers are 0, 1, 2, ...

    Args:
        t_s: (M,) non-decreasing stamps, s (NaN allowed).
    Returns:
        (M,) frame numbers (floats).
    """
    t = np.asarray(t_s, dtype=float)
    k = np.arange(t.shape[0], dtype=float)
    idx = np.flatnonzero(np.isfinite(t))
    if idx.size < 3:
        return k
    d = np.diff(t[idx])
    positive = d[d > 0]
    if positive.size == 0:
        return k
    period = float(np.median(positive))
    steps = np.diff(idx).astype(float)
    gap = d > truth_gap_limit_s(t)
    if not gap.any():
        return k
    steps[gap] = np.maximum(steps[gap], np.round(d[gap] / period))
    numbers = idx[0] + np.concatenate([[0.0], np.cumsum(steps)])
    k[idx] = numbers
    nan = np.flatnonzero(~np.isfinite(t))
    k[nan] = np.interp(nan, idx, numbers)
    return k


@dataclass(frozen=True)
class _Prepared:
    """One recording, preprocessed for the fit."""

    source: str
    t_imu: Array  # (N,)
    windows: Windows  # VICON increments (VICON clock and body frame) and ∫ (w - b_w) dt in counts·s (forward)
    raw: RawImu
    gyro_bias_counts: Array
    drop: NDArray[np.bool_]
    truth: GroundTruth


def _prepare(
    raw: RawImu,
    truth: GroundTruth,
    drops: list[tuple[int, int]] | None,
    window_s: float,
    stride_s: float,
    max_static_s: float,
    regularize_truth_time: bool,
) -> _Prepared:
    if not isinstance(raw, RawImu) or not isinstance(truth, GroundTruth):
        raise OrientrackError(
            f"expected (RawImu, GroundTruth) pairs, got ({type(raw).__name__}, {type(truth).__name__})"
        )
    static = detect_static_interval(raw, max_duration_s=max_static_s)
    _, b_w = static_biases(raw, static, np.full(3, DatasheetParams().acc_scale_g_per_count))
    if drops is None:
        drops = detect_gyro_dropouts(raw)
    t = np.asarray(raw.t_s, dtype=float)
    drop = dropout_mask(t.shape[0], drops)
    cum = integrated(t, np.asarray(raw.gyro_counts, dtype=float) - b_w)
    cum_drop = integrated(t, drop.astype(float))

    tv = np.asarray(truth.t_s, dtype=float)
    if tv.ndim != 1 or tv.shape[0] < 3:
        raise OrientrackError(f"expected at least 3 ground-truth frames, got {tv.shape} ({truth.source})")
    if regularize_truth_time:
        tv = regularize_times(tv)
    # Marker-swap flips (set 2) out of every fit.
    R = truth_without_glitches(GroundTruth(tv, np.asarray(truth.R_world_body, dtype=float))).R_world_body
    t_a, t_b, phi = reference_increments(tv, R, window_s, stride_s)
    truth_used = GroundTruth(t_s=tv, R_world_body=R, source=truth.source)
    return _Prepared(
        source=raw.source,
        t_imu=t,
        windows=Windows(t_a=t_a, t_b=t_b, phi=phi, t_imu=t, cum_rate=cum, cum_drop=cum_drop),
        raw=raw,
        gyro_bias_counts=b_w,
        drop=drop,
        truth=truth_used,
    )


def _window_rows(p: _Prepared, offset_s: float) -> tuple[Array, Array, Array]:
    """Integrated counts over each window on the IMU clock, the VICON increments, and the window lengths."""
    return p.windows.pairs(offset_s)


def _fit_M(rows: list[tuple[Array, Array, Array]], iterations: int = 8) -> tuple[Array, Array, Array]:
    """Robust LS for Y ≈ X M^T (rows stacked over recordings). Returns (M, residual norms, weights)."""
    X = np.concatenate([r[0] for r in rows])
    Y = np.concatenate([r[1] for r in rows])
    if X.shape[0] < 12:
        raise OrientrackError(
            f"expected at least 12 usable gyro windows to fit the gyro matrix, got {X.shape[0]}"
        )
    Mt, rn, w = robust_lstsq(X, Y, iterations)
    return Mt.T, rn, w


def _recording_cost(p: _Prepared, M: Array, offset_s: float) -> float:
    X, Y, _ = _window_rows(p, offset_s)
    # Huber cost normalised per window (robust to glitches, smooth in the offset; inf without a window).
    return huber_mean(np.linalg.norm(Y - X @ M.T, axis=1))


def _fit_offset(p: _Prepared, M: Array, search_s: float, center_s: float = 0.0) -> float:
    grid = center_s + np.arange(-search_s, search_s + 1e-12, 0.01)
    costs = np.array([_recording_cost(p, M, o) for o in grid])
    if not np.any(np.isfinite(costs)):
        raise OrientrackError(
            f"expected IMU and ground truth to overlap in time, got no common window ({p.source})"
        )
    k = int(np.nanargmin(costs))
    res = minimize_scalar(
        lambda o: _recording_cost(p, M, o),
        bounds=(grid[k] - 0.012, grid[k] + 0.012),
        method="bounded",
        options={"xatol": 1e-5},
    )
    return float(res.x) if res.fun <= costs[k] else float(grid[k])


def _up_from_params(u: Array) -> Array:
    v = np.array([u[0], u[1], 1.0])
    return v / np.linalg.norm(v)


def _fit_acc(
    preps: list[_Prepared],
    offsets: Array,
    M: Array,
    still_rate_rad_s: float,
    fit_world_up: bool,
    max_samples: int = 6000,
    scale_prior_rel: float = 0.03,
    bias_prior_counts: float = 5.0,
) -> tuple[Array, Array, Array, Array, float, int]:
    """Fit s, b_a, R_body_vicon (and the VICON world up) at still samples. Returns (s, b, R_bv, up, rms, n).

    Weak priors (scale within ``scale_prior_rel`` of 335 mV/g, bias within ``bias_prior_counts`` of the
    static-interval level) keep the fit well posed when the recordings barely tilt: for a body that stays
    level, the z scale and z bias, and the x/y biases and the alignment's roll/pitch, are nearly degenerate.
    """
    acc_rows, g_rows, static_means = [], [], []
    ds = DatasheetParams()
    for p, off in zip(preps, offsets, strict=True):
        omega_v = (np.asarray(p.raw.gyro_counts, float) - p.gyro_bias_counts) @ M.T
        still = (np.linalg.norm(omega_v, axis=1) < still_rate_rad_s) & ~p.drop
        t_true = p.t_imu + off
        tv = p.truth.t_s
        inside = (t_true >= tv[0]) & (t_true <= tv[-1])
        idx = np.clip(np.searchsorted(tv, t_true, side="right") - 1, 0, tv.shape[0] - 2)
        Rv = p.truth.R_world_body
        # Nearest frame (rates are small at still samples, so interpolation is not needed).
        nearest = np.where(np.abs(tv[idx + 1] - t_true) < np.abs(tv[idx] - t_true), idx + 1, idx)
        frame_ok = finite_frames(Rv)[nearest]
        use = still & inside & frame_ok
        acc_rows.append(np.asarray(p.raw.acc_counts, float)[use])
        g_rows.append(np.swapaxes(Rv[nearest[use]], -1, -2))  # R_vicon_world per sample
        k = detect_static_interval(p.raw, max_duration_s=5.0).n_samples
        static_means.append(np.asarray(p.raw.acc_counts, float)[:k].mean(axis=0))
    A = np.concatenate(acc_rows)
    Rvw = np.concatenate(g_rows)
    if A.shape[0] < 20:
        raise OrientrackError(
            f"expected at least 20 slowly-turning samples to fit the accelerometer, got {A.shape[0]}"
        )
    if A.shape[0] > max_samples:
        sel = np.linspace(0, A.shape[0] - 1, max_samples).round().astype(int)
        A, Rvw = A[sel], Rvw[sel]
    # Prior / initial guess: ADXL335 at 3.3 V (~335 mV/g, dataset README); bias: static level reads +1 g on z.
    s0 = np.full(3, ds.vref_v / ds.adc_max / 0.335)
    b0 = np.mean(static_means, axis=0) - np.array([0.0, 0.0, 1.0]) / s0
    sigma_data_g = 0.02

    def unpack(x: Array) -> tuple[Array, Array, Array, Array]:
        s = s0 * (1.0 + x[0:3])
        b = b0 + x[3:6] * 10.0
        R_bv = so3.exp(x[6:9])
        up = _up_from_params(x[9:11]) if fit_world_up else np.array([0.0, 0.0, 1.0])
        return s, b, R_bv, up

    def data_resid(x: Array) -> Array:
        s, b, R_bv, up = unpack(x)
        pred = (R_bv @ (Rvw @ up)[..., None])[..., 0]
        return ((A - b) * s - pred).ravel()

    # Gauss-Newton with Huber IRLS on the data rows and quadratic priors (outside the robust loss, so
    # they cannot be traded for a few outliers); forward-difference Jacobian, 11 parameters.
    prior_sigma = np.concatenate(
        [np.full(3, scale_prior_rel), np.full(3, bias_prior_counts / 10.0), np.full(5, 1e3)]
    )
    n_par = 11 if fit_world_up else 9
    # Weighted by the sample count: systematic errors (linear acceleration that correlates with the pose)
    # do not average out, so the priors must not fade as the data grow.
    prior_w = A.shape[0] * (sigma_data_g / prior_sigma[:n_par]) ** 2
    x = np.zeros(11)
    for _ in range(30):
        r = data_resid(x)
        rn3 = np.linalg.norm(r.reshape(-1, 3), axis=1)
        w = np.repeat(huber_weights(rn3, 2.0 * sigma_data_g), 3)
        J = np.empty((r.shape[0], n_par))
        for j in range(n_par):
            h = 1e-6
            xp = x.copy()
            xp[j] += h
            J[:, j] = (data_resid(xp) - r) / h
        H = J.T @ (J * w[:, None]) + np.diag(prior_w)
        g = J.T @ (w * r) + prior_w * x[:n_par]
        dx = -np.linalg.solve(H, g)
        x[:n_par] += dx
        if np.max(np.abs(dx)) < 1e-9:
            break
    s, b, R_bv, up = unpack(x)
    rn = np.linalg.norm(data_resid(x).reshape(-1, 3), axis=1)
    return s, b, R_bv, up, float(np.sqrt(np.mean(rn**2))), int(A.shape[0])


def fit_calibration(
    recordings: list[tuple[RawImu, GroundTruth]],
    dropouts: list[list[tuple[int, int]] | None] | None = None,
    *,
    window_s: float = 0.2,
    stride_s: float = 0.05,
    offset_search_s: float = 1.0,
    still_rate_rad_s: float = 0.3,
    fit_world_up: bool = False,
    regularize_truth_time: bool = True,
    max_static_s: float = 5.0,
    outer_iterations: int = 3,
) -> LearnedCalibration:
    """Learn G, s, b_a, R_body_vicon and the clock offsets jointly from IMU + VICON recordings.

    Args:
        recordings: [(raw IMU, VICON ground truth)], the truth on its own clock (NaN frames allowed).
        dropouts: per recording, [start, end) gyro dropout ranges (None: detected with
            :func:`orientrack.dropouts.detect_gyro_dropouts`).
        window_s: gyro increment window, s.
        stride_s: spacing of the window starts, s.
        offset_search_s: clock offsets are searched in ±offset_search_s, s.
        still_rate_rad_s: samples turning slower than this feed the accelerometer fit, rad/s.
        fit_world_up: also fit the VICON world's up direction (2 parameters) instead of assuming +z. Off by
            default: the scores assume VICON z is up, and leave-one-out tilt is better without it (median
            0.91 vs 1.07 deg with GN), as the up direction trades off against R_body_vicon and the biases.
        regularize_truth_time: replace jittery VICON stamps by a regular grid (:func:`regularize_times`)
            before fitting; the learned clock offsets refer to that grid.
        max_static_s: cap of each recording's static interval (gyro bias), s.
        outer_iterations: alternations between the gyro matrix and the clock offsets.
    Returns:
        The learned calibration with per-parameter values and fit residuals.
    """
    if not recordings:
        raise OrientrackError("expected at least one (RawImu, GroundTruth) recording, got none")
    if dropouts is not None and len(dropouts) != len(recordings):
        raise OrientrackError(
            f"expected one dropout list per recording ({len(recordings)}), got {len(dropouts)}"
        )
    preps = [
        _prepare(
            raw,
            truth,
            None if dropouts is None else dropouts[i],
            window_s,
            stride_s,
            max_static_s,
            regularize_truth_time,
        )
        for i, (raw, truth) in enumerate(recordings)
    ]
    ds = DatasheetParams()
    M = np.eye(3) * ds.gyro_scale_rad_s_per_count
    offsets = np.array([_fit_offset(p, M, offset_search_s) for p in preps])
    for it in range(outer_iterations):
        M, _, _ = _fit_M([_window_rows(p, o) for p, o in zip(preps, offsets, strict=True)])
        if it < outer_iterations - 1:
            offsets = np.array([_fit_offset(p, M, 0.05, o) for p, o in zip(preps, offsets, strict=True)])
    rows = [_window_rows(p, o) for p, o in zip(preps, offsets, strict=True)]
    M, rn, w = _fit_M(rows)
    lengths = np.concatenate([r[2] for r in rows])
    rate_res = rn / lengths
    per_rec = []
    start = 0
    for r in rows:
        k = r[0].shape[0]
        sel = slice(start, start + k)
        good = w[sel] > 0
        per_rec.append(float(np.sqrt(np.mean(rate_res[sel][good] ** 2))) if np.any(good) else float("nan"))
        start += k
    s, b, R_bv, up, acc_rms, n_still = _fit_acc(preps, offsets, M, still_rate_rad_s, fit_world_up)
    G = R_bv @ M
    good = w > 0
    return LearnedCalibration(
        gyro_matrix_rad_s_per_count=G,
        acc_scale_g_per_count=s,
        acc_bias_counts=b,
        R_body_vicon=R_bv,
        clock_offset_s=float(np.median(offsets)),
        clock_offsets_s=offsets,
        up_vicon_world=up,
        gyro_residual_rms_rad_s=float(np.sqrt(np.mean(rate_res[good] ** 2))),
        gyro_residual_rms_per_recording_rad_s=np.array(per_rec),
        acc_residual_rms_g=acc_rms,
        n_windows=int(good.sum()),
        n_still=n_still,
        sources=tuple(p.source for p in preps),
        window_s=float(window_s),
        datasheet_gyro_scale_rad_s_per_count=ds.gyro_scale_rad_s_per_count,
        meta={
            "stride_s": stride_s,
            "still_rate_rad_s": still_rate_rad_s,
            "fit_world_up": fit_world_up,
            "regularize_truth_time": regularize_truth_time,
            "windows_rejected": int((~good).sum()),
            "M_vicon_rad_s_per_count": M.tolist(),
        },
    )


def estimate_clock_offset(
    raw: RawImu,
    truth: GroundTruth,
    learned: LearnedCalibration,
    *,
    search_s: float = 1.0,
    regularize_truth_time: bool = True,
) -> float:
    """The VICON-minus-IMU clock offset of one recording, given a learned calibration (gyro vs VICON rates).

    Uses the recording's ground truth, so it is an evaluation-time alignment (like the heading offset), not a
    calibration parameter.

    Returns:
        Offset in s (on the regularised VICON grid if ``regularize_truth_time``).
    """
    p = _prepare(raw, truth, None, learned.window_s, 0.05, 5.0, regularize_truth_time)
    M = learned.R_body_vicon.T @ learned.gyro_matrix_rad_s_per_count
    o = _fit_offset(p, M, search_s)
    return o


def calibration_from_learned(
    learned: LearnedCalibration,
    raw: RawImu,
    *,
    acc_bias: str = "learned",
    max_static_s: float = 5.0,
) -> Calibration:
    """A Calibration for a new recording: learned scales, gyro bias from the recording's static interval.

    Args:
        learned: the learned calibration.
        raw: the new recording.
        acc_bias: "learned" (the fitted shared zero-g level) or "static" (mean of the static interval minus
            +1 g on body z, assuming the body is level at rest).
        max_static_s: cap of the static interval, s.
    Returns:
        A Calibration with method "learned".
    """
    if acc_bias not in ("learned", "static"):
        raise OrientrackError(f"expected acc_bias 'learned' or 'static', got {acc_bias!r}")
    static = detect_static_interval(raw, max_duration_s=max_static_s)
    s = np.asarray(learned.acc_scale_g_per_count, dtype=float)
    b_a_static, b_w = static_biases(raw, static, s)
    b_a = np.asarray(learned.acc_bias_counts, dtype=float) if acc_bias == "learned" else b_a_static
    return Calibration(
        acc_bias_counts=b_a.copy(),
        gyro_bias_counts=b_w,
        acc_scale_g_per_count=s.copy(),
        gyro_matrix_rad_s_per_count=np.asarray(learned.gyro_matrix_rad_s_per_count, dtype=float).copy(),
        static=static,
        method="learned",
        meta={
            "acc_bias": acc_bias,
            "clock_offset_s": float(learned.clock_offset_s),
            "gyro_residual_rms_rad_s": float(learned.gyro_residual_rms_rad_s),
            "vref_v": DatasheetParams().vref_v,
            "adc_max": DatasheetParams().adc_max,
        },
    )


def gyro_rate_residual(
    learned: LearnedCalibration,
    raw: RawImu,
    truth: GroundTruth,
    *,
    clock_offset_s: float | None = None,
    regularize_truth_time: bool = True,
) -> dict:
    """Held-out check: RMS of (VICON window increment - calibrated gyro integral) / window, rad/s.

    Args:
        learned: the calibration (not fitted on this recording, for a fair check).
        raw, truth: the recording.
        clock_offset_s: offset to use (None: the learned median offset).
        regularize_truth_time: as in :func:`fit_calibration`.
    Returns:
        dict with "rms_rad_s" (robust: windows beyond 6 robust sigmas dropped), "rms_all_rad_s", "median_rad_s",
        "n_windows", "datasheet_rms_rad_s" (the same with the datasheet scale, for comparison).
    """
    p = _prepare(raw, truth, None, learned.window_s, 0.05, 5.0, regularize_truth_time)
    off = learned.clock_offset_s if clock_offset_s is None else clock_offset_s
    X, Y, L = _window_rows(p, off)
    if X.shape[0] == 0:
        raise OrientrackError(
            f"expected IMU and ground truth to overlap, got no common window ({raw.source})"
        )
    out: dict[str, float] = {"n_windows": int(X.shape[0])}
    M_learned = learned.R_body_vicon.T @ learned.gyro_matrix_rad_s_per_count
    for name, M in (
        ("", M_learned),
        ("datasheet_", np.eye(3) * DatasheetParams().gyro_scale_rad_s_per_count),
    ):
        r = np.linalg.norm(Y - X @ M.T, axis=1) / L
        keep = r <= 6 * 1.4826 * np.median(r) + 1e-12
        out[name + "rms_rad_s"] = float(np.sqrt(np.mean(r[keep] ** 2)))
        if not name:
            out["rms_all_rad_s"] = float(np.sqrt(np.mean(r**2)))
            out["median_rad_s"] = float(np.median(r))
    return out


def level_rotation(up_world: Array) -> Array:
    """The smallest rotation taking the unit vector ``up_world`` to +z (turns a tilted truth world level).

    Args:
        up_world: (3,) up direction in the truth's world frame.
    Returns:
        (3, 3) R_level_world.
    """
    u = np.asarray(up_world, dtype=float)
    u = u / np.linalg.norm(u)
    axis = np.cross(u, [0.0, 0.0, 1.0])
    s, c = float(np.linalg.norm(axis)), float(u[2])
    if s < 1e-12:
        return np.eye(3)
    return so3.exp(axis / s * np.arctan2(s, c))


TRUTH_SLERPED = True
"""Scores under a learned calibration slerp the truth at t + clock offset (``interpolate`` of
:func:`orientrack.evaluate.score_trajectory`): the offsets are fitted on a continuous time axis (window ends
interpolated), and the closest frame in the past would add 0-10 ms of lag on top of them."""


def truth_for_scoring(truth: GroundTruth, learned: Any) -> GroundTruth:
    """The VICON truth as the benchmark scores it: regular stamps and a level world.

    The learned clock offsets refer to VICON stamps regularised by
    :func:`orientrack.regularize_times` (the raw stamps jitter by 3-5 ms), so the truth is put
    on that grid; and the VICON world, whose up direction the fit finds slightly tilted
    (``learned.up_vicon_world``, fitted on the training sets), is turned so that its z is up, as the scores
    assume.

    Args:
        truth: the VICON ground truth.
        learned: the learned calibration (fitted on other recordings).
    Returns:
        GroundTruth with (M,) regular t_s and (M, 3, 3) R_world_body in a z-up world.
    """
    R_level = level_rotation(getattr(learned, "up_vicon_world", np.array([0.0, 0.0, 1.0])))
    R = np.einsum("ij,njk->nik", R_level, np.asarray(truth.R_world_body, dtype=float))
    return GroundTruth(regularize_times(truth.t_s), R, truth.source)
