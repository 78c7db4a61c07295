"""Scores of an orientation trajectory against ground truth: alignment, SO(3) angle error, tilt / heading split.

Frames. The estimate is ``R_world_body`` of the IMU body (x forward, y left, z up) in a world whose z is up
(gravity) and whose heading is arbitrary (a 6-axis IMU cannot observe it; the solvers start at the identity).
Motion capture tracks its own body frame ("truth body", e.g. the VICON markers' frame) in its own world. The
constant rotation between the two bodies is ``R_body_truth`` (maps truth-body coordinates to IMU-body
coordinates), so the truth orientation of the IMU body, which is what every score compares against, is

    R_world_body_true = R_world_truth @ R_body_truth.T        (= R_world_truth @ R_truth_body).

With ``R_body_truth=None`` the two bodies are taken as the same. The truth world's z is assumed to be up; any
heading difference between the two worlds is removed by the heading-aligned scores.

Time. The truth clock is the IMU clock plus ``clock_offset_s``: the truth frame for IMU time t is looked up at
t + clock_offset_s, by the closest-in-the-past rule (or by slerp between neighbouring frames on request).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from orientrack import quat, so3
from orientrack.data import BroadTrial, GroundTruth
from orientrack.errors import OrientrackError

Array = NDArray[np.float64]


def _finite_frames(R: Array) -> NDArray[np.bool_]:
    return np.all(np.isfinite(R.reshape(R.shape[0], -1)), axis=1)


def detect_truth_glitches(
    truth: GroundTruth, *, max_rate_rad_s: float = 10.0, max_duration_s: float = 1.0
) -> NDArray[np.bool_]:
    """Frames of a motion-capture glitch: a jump away and a matching jump back within ``max_duration_s``.

    A jump is a frame-to-frame rotation faster than ``max_rate_rad_s`` (the ECE276A gyros saturate at
    300 deg/s = 5.2 rad/s, so the body cannot turn faster); it is paired with the next jump whose rotation
    vector approximately cancels it (|φ1 + φ2| < half of |φ1|), and the frames between them are flagged.
    ECE276A VICON set 2 has two such glitches (a 15.8 deg yaw flip for 0.45 s at 34.7 s, and one of 0.05 s).
    Unpaired jumps are left alone (no way to tell which side is wrong). NaN frames break the pairing.

    Args:
        truth: (M,) frames.
        max_rate_rad_s: rates above this are jumps, rad/s.
        max_duration_s: longest glitch, s.
    Returns:
        (M,) bool, True on glitch frames.
    """
    t = np.asarray(truth.t_s, dtype=float)
    R = np.asarray(truth.R_world_body, dtype=float)
    bad = np.zeros(t.shape[0], dtype=bool)
    if t.shape[0] < 3:
        return bad
    ok = _finite_frames(R)
    pair = ok[:-1] & ok[1:]
    Ra = np.where(pair[:, None, None], R[:-1], np.eye(3))
    Rb = np.where(pair[:, None, None], R[1:], np.eye(3))
    phi = so3.log(np.swapaxes(Ra, -1, -2) @ Rb)
    period = float(np.median(np.diff(t))) if t.shape[0] > 1 else 0.01
    dt = np.maximum(np.diff(t), 0.5 * period)
    jumps = np.flatnonzero(pair & (np.linalg.norm(phi, axis=1) > max_rate_rad_s * dt))
    used: set[int] = set()
    for a_i, a in enumerate(jumps):
        if a in used:
            continue
        for b in jumps[a_i + 1 :]:
            if t[b] - t[a] > max_duration_s:
                break
            if b not in used and np.linalg.norm(phi[a] + phi[b]) < 0.5 * np.linalg.norm(phi[a]):
                bad[a + 1 : b + 1] = True
                used.update((int(a), int(b)))
                break
    return bad


def truth_without_glitches(truth: GroundTruth, glitch: ArrayLike | None = None) -> GroundTruth:
    """The truth with the frames of :func:`detect_truth_glitches` (or ``glitch``) set to NaN, as the scores see it.

    Args:
        truth: (M,) frames.
        glitch: (M,) bool frames to drop; None detects them.
    Returns:
        GroundTruth (the input itself when nothing is dropped).
    """
    bad = detect_truth_glitches(truth) if glitch is None else np.asarray(glitch, dtype=bool)
    if not np.any(bad):
        return truth
    R = np.asarray(truth.R_world_body, dtype=float).copy()
    R[bad] = np.nan
    return GroundTruth(truth.t_s, R, truth.source)


@dataclass(frozen=True)
class TruthGyroCheck:
    """The truth's rotation against the gyro's over consecutive windows (:func:`truth_gyro_disagreement`).

    Attributes:
        start, end: (K,) int64 sample indices a, b of each window (b is the next window's a).
        disagreement_rad: (K,) |Log(ΔR_true^T ΔR_gyro)|, rad; NaN where a sample of the window (its end
            included) has no valid truth or the gyro is invalid.
        gyro_turn_rad: (K,) the angle the gyro turns over the window, rad (invalid samples held).
        endpoint_turn_rad: (K,) the gyro's turn over one sample at each end of the window, summed, rad: what a
            sub-sample misalignment of the two clocks can add to the disagreement.
    """

    start: NDArray[np.int64]
    end: NDArray[np.int64]
    disagreement_rad: Array
    gyro_turn_rad: Array
    endpoint_turn_rad: Array


def truth_gyro_disagreement(
    t_s: ArrayLike,
    omega_body_rad_s: ArrayLike,
    R_world_true: ArrayLike,  # noqa: N803
    valid: ArrayLike,
    *,
    window_s: float = 0.5,
    invalid: ArrayLike | None = None,
    gyro_timing: str = "forward",
) -> TruthGyroCheck:
    """A check of the truth: how far its rotation over consecutive windows is from the gyro's.

    Over a window of samples a..b the truth turns by ΔR_true = R_true,a^T R_true,b (body frame) and the gyro by
    ΔR_gyro = Π_{t=a}^{b-1} exp(ω_t Δt_t) (``gyro_timing`` "forward"; "backward" uses ω_{t+1}, as the solvers
    do); the disagreement is |Log(ΔR_true^T ΔR_gyro)|. Over half a second a calibrated gyro's own error is small
    (a 0.005 rad/s bias: 0.14 deg; a 0.1 % scale error: 0.1 % of the turn), so a disagreement of degrees while
    the body turns slowly means the truth moved without the IMU (a marker slip, a refit of the tracked body,
    the IMU board shifting on its mount) or a gyro fault that is not a detected dropout: either way no estimate
    from this IMU can follow the truth there.

    Args:
        t_s: (T,) strictly increasing IMU times, s.
        omega_body_rad_s: (T, 3) calibrated body rates, rad/s.
        R_world_true: (T, 3, 3) truth orientation of the IMU body at the IMU times (see :func:`align_truth`,
            times R_body_truth.T).
        valid: (T,) bool, samples with a valid truth (align the truth of :func:`truth_without_glitches` to leave
            out what the scores leave out).
        window_s: window length, s (whole samples at the median step; windows do not overlap).
        invalid: (T,) bool or None, samples whose gyro reading is not a rate (dropouts): their windows are NaN.
        gyro_timing: "forward" (ω_t over [t, t+1]) or "backward" (ω_{t+1}).
    Returns:
        TruthGyroCheck.
    """
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(omega_body_rad_s, dtype=float)
    R = np.asarray(R_world_true, dtype=float)
    ok = np.asarray(valid, dtype=bool)
    n = t.shape[0]
    if t.ndim != 1 or w.shape != (n, 3) or R.shape != (n, 3, 3) or ok.shape != (n,):
        raise OrientrackError(
            "expected t_s (T,), omega_body_rad_s (T, 3), R_world_true (T, 3, 3) and valid (T,), got "
            f"{t.shape}, {w.shape}, {R.shape} and {ok.shape}"
        )
    if not window_s > 0:
        raise OrientrackError(f"expected window_s > 0, got {window_s}")
    if gyro_timing not in ("forward", "backward"):
        raise OrientrackError(f"expected gyro_timing 'forward' or 'backward', got {gyro_timing!r}")
    bad_gyro = ~np.all(np.isfinite(w), axis=1)
    if invalid is not None:
        inv = np.asarray(invalid, dtype=bool)
        if inv.shape != (n,):
            raise OrientrackError(f"expected invalid of shape ({n},), got {inv.shape}")
        bad_gyro |= inv
    if n < 2:
        empty = np.zeros(0, dtype=np.int64)
        return TruthGyroCheck(empty, empty, np.zeros(0), np.zeros(0), np.zeros(0))
    # The rate used over step [t, t+1] and whether it is a rate.
    shift = 1 if gyro_timing == "backward" else 0
    w_step = w[shift : n - 1 + shift]
    bad_step = bad_gyro[shift : n - 1 + shift]
    dt = np.diff(t)
    turn_step = np.where(bad_step, 0.0, np.linalg.norm(np.nan_to_num(w_step), axis=1) * dt)
    step = max(1, int(round(window_s / float(np.median(dt)))))
    start = np.arange(0, n - step, step, dtype=np.int64)
    end = start + step
    q_gyro = quat.identity((start.shape[0],))
    for j in range(step):
        i = start + j
        phi = np.where(bad_step[i, None], 0.0, w_step[i] * dt[i, None])
        q_gyro = quat.multiply(q_gyro, quat.from_rotvec(phi))
    R_gyro = quat.to_matrix(q_gyro)
    dR_true = np.swapaxes(R[start], -1, -2) @ R[end]
    angle = so3.angle(np.swapaxes(dR_true, -1, -2) @ R_gyro)
    # A window is scorable when every sample a..b has truth and every gyro step a..b-1 is a rate.
    bad = np.concatenate([[0], np.cumsum(~ok)])
    bad_w = np.concatenate([[0], np.cumsum(bad_step)])
    usable = (bad[end + 1] - bad[start] == 0) & (bad_w[end] - bad_w[start] == 0)
    return TruthGyroCheck(
        start,
        end,
        np.where(usable, angle, np.nan),
        so3.angle(R_gyro),
        turn_step[start] + turn_step[end - 1],
    )


TRUTH_CHECK_MIN_RAD = float(np.radians(1.0))
TRUTH_CHECK_TURN_ALLOWANCE = 0.02
"""Default flag rule of :func:`flag_truth_windows`: a window is the truth's fault when the truth and a calibrated
gyro disagree by more than 1 deg plus 2 % of the gyro's turn (scale errors grow with the turn) plus the gyro's
turn over one sample at each end (what a sub-sample clock misalignment adds)."""


def flag_truth_windows(
    check: TruthGyroCheck,
    min_rad: float = TRUTH_CHECK_MIN_RAD,
    turn_allowance: float = TRUTH_CHECK_TURN_ALLOWANCE,
) -> NDArray[np.bool_]:
    """Windows of a :class:`TruthGyroCheck` where the truth moved without the IMU.

    Args:
        check: the check.
        min_rad: disagreement always allowed, rad.
        turn_allowance: disagreement allowed per radian of turn (the gyro's relative scale error).
    Returns:
        (K,) bool; windows with a NaN disagreement are never flagged.
    """
    allowed = min_rad + turn_allowance * check.gyro_turn_rad + check.endpoint_turn_rad
    return np.nan_to_num(check.disagreement_rad, nan=-1.0) > allowed


def align_truth(
    t_s_imu: ArrayLike,
    truth: GroundTruth,
    clock_offset_s: float = 0.0,
    *,
    interpolate: bool = False,
) -> tuple[Array, NDArray[np.bool_]]:
    """Ground-truth orientations at the IMU sample times.

    The truth frame for IMU time t is the latest one at or before t + clock_offset_s (binary search, clamped),
    or with ``interpolate`` the slerp between that frame and the next. A sample is invalid where the frame(s)
    used contain NaN, or t + clock_offset_s lies outside [truth.t_s[0], truth.t_s[-1]]; invalid samples get
    the identity so downstream math never sees NaN. No overlap at all gives an all-False mask (the caller
    turns it into an error).

    Args:
        t_s_imu: (N,) IMU times, s (IMU clock).
        truth: ground truth, (M,) times on the truth clock and (M, 3, 3) R_world_truth (NaN frames allowed).
        clock_offset_s: truth clock minus IMU clock, s.
        interpolate: slerp between neighbouring truth frames instead of taking the previous one.
    Returns:
        (R_world_truth (N, 3, 3), valid (N,) bool).
    """
    t = np.asarray(t_s_imu, dtype=float)
    t_gt = np.asarray(truth.t_s, dtype=float)
    R_gt = np.asarray(truth.R_world_body, dtype=float)
    if t.ndim != 1:
        raise OrientrackError(f"expected IMU times of shape (N,), got {t.shape}")
    if t_gt.ndim != 1 or R_gt.shape != (t_gt.shape[0], 3, 3) or t_gt.shape[0] == 0:
        raise OrientrackError(
            f"expected ground truth with t_s (M,) and R_world_body (M, 3, 3), M >= 1, got {t_gt.shape} and "
            f"{R_gt.shape}" + (f" ({truth.source})" if truth.source else "")
        )
    n = t.shape[0]
    out = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    ok_frame = _finite_frames(R_gt) & np.isfinite(t_gt)
    tq = t + float(clock_offset_s)
    t_ok = np.where(np.isfinite(t_gt), t_gt, np.inf)
    first, last = (
        (t_gt[np.isfinite(t_gt)].min(), t_gt[np.isfinite(t_gt)].max())
        if np.any(np.isfinite(t_gt))
        else (
            np.inf,
            -np.inf,
        )
    )
    in_span = np.isfinite(tq) & (tq >= first) & (tq <= last)
    idx = np.clip(np.searchsorted(t_ok, tq, side="right") - 1, 0, t_gt.shape[0] - 1)
    if not interpolate:
        valid = in_span & ok_frame[idx]
        out[valid] = R_gt[idx[valid]]
        return out, valid
    nxt = np.minimum(idx + 1, t_gt.shape[0] - 1)
    valid = in_span & ok_frame[idx] & ok_frame[nxt]
    if np.any(valid):
        i0, i1 = idx[valid], nxt[valid]
        span = t_gt[i1] - t_gt[i0]
        tau = np.where(span > 0, (tq[valid] - t_gt[i0]) / np.where(span > 0, span, 1.0), 0.0)
        q0 = quat.from_matrix(R_gt[i0])
        q1 = quat.from_matrix(R_gt[i1])
        out[valid] = quat.to_matrix(quat.slerp(q0, q1, np.clip(tau, 0.0, 1.0)))
    return out, valid


def rotation_angle_error(R_est: ArrayLike, R_true: ArrayLike) -> Array:
    """Geodesic angle between orientations, θ = arccos((tr(R_true^T R_est) - 1) / 2), via atan2 (stable).

    Args:
        R_est, R_true: (..., 3, 3) R_world_body; leading axes broadcast.
    Returns:
        (...,) angles in rad, in [0, π].
    """
    R_est = np.asarray(R_est, dtype=float)
    R_true = np.asarray(R_true, dtype=float)
    return so3.angle(np.swapaxes(R_true, -1, -2) @ R_est)


def tilt_error(R_est: ArrayLike, R_true: ArrayLike) -> Array:
    """Angle between the estimated and the true world-up direction seen in the body frame (heading-free).

    The up direction in body coordinates is R_world_body^T e_z, the third row of R_world_body; any rotation
    about world z applied to either orientation leaves it unchanged.

    Args:
        R_est, R_true: (..., 3, 3) R_world_body.
    Returns:
        (...,) angles in rad, in [0, π].
    """
    z_est = np.asarray(R_est, dtype=float)[..., 2, :]
    z_true = np.asarray(R_true, dtype=float)[..., 2, :]
    c = np.sum(z_est * z_true, axis=-1)
    s = np.linalg.norm(np.cross(z_est, z_true), axis=-1)
    return np.arctan2(s, c)


def _heading_closed_form(R_est: Array, R_true: Array) -> float:
    # argmin_ψ Σ ||Rz(ψ) R_est - R_true||_F² = argmax tr(Rz(ψ) M), M = Σ R_est R_true^T.
    M = np.einsum("nij,nkj->ik", R_est, R_true)
    return float(np.arctan2(M[0, 1] - M[1, 0], M[0, 0] + M[1, 1]))


def best_heading_offset(R_est: ArrayLike, R_true: ArrayLike, mask: ArrayLike | None = None) -> float:
    """The rotation about world z, ψ, that minimises the RMS angle error of Rz(ψ) R_est against R_true.

    Closed form for the chordal (Frobenius) version, ψ0 = atan2(M01 - M10, M00 + M11) with M = Σ R_est R_true^T,
    then a bounded Brent refinement of the geodesic RMS on ψ0 ± 0.5 rad.

    Args:
        R_est, R_true: (N, 3, 3) R_world_body.
        mask: (N,) bool, the samples to use (default all).
    Returns:
        ψ in rad, wrapped to (-π, π]; the aligned estimate is so3.rot_z(ψ) @ R_est.
    """
    R_est = np.asarray(R_est, dtype=float)
    R_true = np.asarray(R_true, dtype=float)
    if R_est.ndim != 3 or R_est.shape[1:] != (3, 3) or R_true.shape != R_est.shape:
        raise OrientrackError(
            f"expected R_est and R_true of equal shape (N, 3, 3), got {R_est.shape}, {R_true.shape}"
        )
    m = np.ones(R_est.shape[0], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != (R_est.shape[0],):
        raise OrientrackError(f"expected mask of shape ({R_est.shape[0]},), got {m.shape}")
    if not np.any(m):
        raise OrientrackError("expected at least one sample to fit the heading offset, got none")
    Re, Rt = R_est[m], R_true[m]
    psi0 = _heading_closed_form(Re, Rt)
    rel = np.swapaxes(Rt, -1, -2)

    def mean_sq(psi: float) -> float:
        return float(np.mean(so3.angle(rel @ (so3.rot_z(psi) @ Re)) ** 2))

    res = minimize_scalar(mean_sq, bounds=(psi0 - 0.5, psi0 + 0.5), method="bounded", options={"xatol": 1e-9})
    psi = float(res.x) if res.fun <= mean_sq(psi0) else psi0
    return float(np.angle(np.exp(1j * psi)))


@dataclass(frozen=True)
class Scores:
    """Errors of a trajectory against ground truth, in degrees (this is an edge: it goes to metrics.json).

    Attributes:
        rms_deg: RMS angle error with the estimate turned about world z so that its heading equals the truth's
            at the first scored sample (heading is unobservable; the tracker's initial heading is arbitrary).
        tilt_rms_deg: RMS tilt error (heading-free), all scored samples.
        rms_heading_aligned_deg: RMS angle error after the single best rotation about world z.
        rms_segment_aligned_deg: RMS angle error with the heading re-fitted on each stretch between gyro
            dropouts, and dropout samples scored by tilt only (equals rms_heading_aligned_deg without dropouts).
        heading_offset_deg: the best heading offset ψ (aligned estimate = Rz(ψ) R_est).
        max_heading_aligned_deg: largest heading-aligned angle error.
        rms_raw_deg: RMS angle error without any alignment.
        valid_samples: samples scored.
        skipped_samples: samples in the mask that could not be scored (NaN truth frames, IMU time outside the
            truth's span, non-finite estimates).
        skipped_nan_truth: of those, samples whose truth frame is NaN.
        skipped_glitch_truth: of those, samples whose truth frame is a motion-capture glitch
            (:func:`detect_truth_glitches`).
        dropout_samples: scored samples inside gyro dropouts.
        segments: number of stretches (between dropouts) with their own heading fit.
        clock_offset_s: the truth-minus-IMU clock offset used, s.
    """

    rms_deg: float
    tilt_rms_deg: float
    rms_heading_aligned_deg: float
    rms_segment_aligned_deg: float
    heading_offset_deg: float
    max_heading_aligned_deg: float
    rms_raw_deg: float
    valid_samples: int
    skipped_samples: int
    skipped_nan_truth: int
    dropout_samples: int
    segments: int
    clock_offset_s: float
    skipped_glitch_truth: int = 0

    def to_dict(self) -> dict:
        """JSON-serialisable dict (plain floats and ints)."""
        return {
            k: (int(v) if isinstance(v, (int, np.integer)) else float(v)) for k, v in asdict(self).items()
        }


def _rms_deg(x: Array) -> float:
    return float(np.rad2deg(np.sqrt(np.mean(x**2)))) if x.size else float("nan")


def score_rotations(
    R_est: ArrayLike,
    R_true: ArrayLike,
    valid: ArrayLike,
    *,
    dropouts: list[tuple[int, int]] | None = None,
    skipped_nan_truth: int = 0,
    clock_offset_s: float = 0.0,
) -> Scores:
    """Scores of aligned rotation sequences (the core of :func:`score_trajectory`).

    Args:
        R_est: (N, 3, 3) estimated R_world_body.
        R_true: (N, 3, 3) true R_world_body of the same (IMU) body.
        valid: (N,) bool, samples to score.
        dropouts: [start, end) sample ranges of gyro dropouts.
        skipped_nan_truth: count to report (the caller knows why samples are invalid).
        clock_offset_s: reported as is.
    Returns:
        Scores. Raises OrientrackError if no sample is valid.
    """
    R_est = np.asarray(R_est, dtype=float)
    R_true = np.asarray(R_true, dtype=float)
    valid = np.asarray(valid, dtype=bool) & _finite_frames(R_est) & _finite_frames(R_true)
    n = R_est.shape[0]
    if not np.any(valid):
        raise OrientrackError(
            "expected estimate and ground truth to overlap in time with finite frames, got no valid sample "
            "(check the clock offset and the truth file)"
        )
    R_est = np.where(valid[:, None, None], R_est, np.eye(3))
    R_true = np.where(valid[:, None, None], R_true, np.eye(3))
    idx = np.flatnonzero(valid)

    theta_raw = rotation_angle_error(R_est[valid], R_true[valid])
    tilt = tilt_error(R_est[valid], R_true[valid])
    i0 = idx[0]
    psi_start = _heading_closed_form(R_est[i0 : i0 + 1], R_true[i0 : i0 + 1])
    theta_start = rotation_angle_error(so3.rot_z(psi_start) @ R_est[valid], R_true[valid])
    psi = best_heading_offset(R_est, R_true, valid)
    theta_aligned = rotation_angle_error(so3.rot_z(psi) @ R_est[valid], R_true[valid])

    in_drop = np.zeros(n, dtype=bool)
    for s, e in dropouts or []:
        in_drop[max(int(s), 0) : max(int(e), 0)] = True
    seg_id = np.cumsum(np.diff(np.concatenate([[0], in_drop.astype(np.int8)])) == -1)  # bumps after a dropout
    errs = [tilt_error(R_est[valid & in_drop], R_true[valid & in_drop])]
    segments = 0
    for k in np.unique(seg_id[valid & ~in_drop]):
        m = valid & ~in_drop & (seg_id == k)
        psi_k = best_heading_offset(R_est, R_true, m)
        errs.append(rotation_angle_error(so3.rot_z(psi_k) @ R_est[m], R_true[m]))
        segments += 1
    theta_seg = np.concatenate(errs)

    return Scores(
        rms_deg=_rms_deg(theta_start),
        tilt_rms_deg=_rms_deg(tilt),
        rms_heading_aligned_deg=_rms_deg(theta_aligned),
        rms_segment_aligned_deg=_rms_deg(theta_seg),
        heading_offset_deg=float(np.rad2deg(psi)),
        max_heading_aligned_deg=float(np.rad2deg(theta_aligned.max())),
        rms_raw_deg=_rms_deg(theta_raw),
        valid_samples=int(valid.sum()),
        skipped_samples=0,
        skipped_nan_truth=int(skipped_nan_truth),
        dropout_samples=int((valid & in_drop).sum()),
        segments=segments,
        clock_offset_s=float(clock_offset_s),
    )


def score_trajectory(
    t_s: ArrayLike,
    q_world_body: ArrayLike,
    truth: GroundTruth,
    *,
    clock_offset_s: float = 0.0,
    R_body_truth: ArrayLike | None = None,
    mask: ArrayLike | None = None,
    dropouts: list[tuple[int, int]] | None = None,
    interpolate: bool = False,
    reject_truth_glitches: bool = True,
) -> Scores:
    """Score an estimated trajectory against ground truth.

    Compares R_world_body_est with R_world_truth(t + clock_offset_s) @ R_body_truth.T (see the module
    docstring). Samples outside ``mask``, with NaN truth or outside the truth's time span are skipped and
    counted, never a crash; no scorable sample at all raises OrientrackError.

    Args:
        t_s: (N,) IMU times, s.
        q_world_body: (N, 4) wxyz estimated orientation of the IMU body.
        truth: ground truth of the tracked body.
        clock_offset_s: truth clock minus IMU clock, s.
        R_body_truth: (3, 3) truth-body -> IMU-body rotation (None: identity).
        mask: (N,) bool, samples to score (e.g. BROAD's movement mask); default all.
        dropouts: [start, end) sample ranges of gyro dropouts (for rms_segment_aligned_deg).
        interpolate: slerp the truth between frames instead of the closest-in-the-past rule.
        reject_truth_glitches: skip (and count) truth frames flagged by :func:`detect_truth_glitches`.
    Returns:
        Scores.
    """
    t = np.asarray(t_s, dtype=float)
    q = np.asarray(q_world_body, dtype=float)
    if t.ndim != 1 or q.shape != (t.shape[0], 4):
        raise OrientrackError(f"expected t_s (N,) and q_world_body (N, 4), got {t.shape} and {q.shape}")
    n = t.shape[0]
    m = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != (n,):
        raise OrientrackError(f"expected mask of shape ({n},), got {m.shape}")
    n_glitch = 0
    if reject_truth_glitches:
        glitch = detect_truth_glitches(truth)
        if np.any(glitch):
            _, hit = align_truth(
                t, GroundTruth(truth.t_s, np.where(glitch[:, None, None], np.eye(3), np.nan)), clock_offset_s
            )
            n_glitch = int((hit & m).sum())
            truth = truth_without_glitches(truth, glitch)
    R_world_truth, valid = align_truth(t, truth, clock_offset_s, interpolate=interpolate)
    if not np.any(valid):
        raise OrientrackError(
            f"expected ground truth overlapping the IMU times, got none: IMU {t[0]:.3f}..{t[-1]:.3f} s + offset "
            f"{clock_offset_s:.3f} s vs truth {np.nanmin(truth.t_s):.3f}..{np.nanmax(truth.t_s):.3f} s"
            + (f" ({truth.source})" if truth.source else "")
        )
    if R_body_truth is not None:
        R_bt = np.asarray(R_body_truth, dtype=float)
        if R_bt.shape != (3, 3):
            raise OrientrackError(f"expected R_body_truth of shape (3, 3), got {R_bt.shape}")
        R_world_true = R_world_truth @ R_bt.T
    else:
        R_world_true = R_world_truth
    finite_q = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(np.where(np.isfinite(q), q, 0), axis=1) > 0)
    R_est = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    R_est[finite_q] = quat.to_matrix(quat.normalize(q[finite_q]))

    # Count why samples are skipped: NaN truth frames within the span are "nan truth".
    _, valid_ignoring_nan = align_truth(
        t,
        GroundTruth(truth.t_s, np.nan_to_num(np.asarray(truth.R_world_body, float)), truth.source),
        clock_offset_s,
    )
    nan_truth = m & valid_ignoring_nan & ~valid  # glitch frames included; subtracted below
    use = m & valid & finite_q
    if not np.any(use):
        raise OrientrackError(
            "expected at least one scorable sample (mask, truth and estimate all valid), got none"
        )
    scores = score_rotations(
        R_est,
        R_world_true,
        use,
        dropouts=dropouts,
        skipped_nan_truth=max(int(nan_truth.sum()) - n_glitch, 0),
        clock_offset_s=clock_offset_s,
    )
    return _replace_skipped(scores, int(m.sum() - use.sum()), n_glitch)


def _replace_skipped(scores: Scores, skipped: int, glitch: int) -> Scores:
    d = asdict(scores)
    d["skipped_samples"] = skipped
    d["skipped_glitch_truth"] = glitch
    return Scores(**d)


def score_broad(trial: BroadTrial, q_world_body: ArrayLike) -> Scores:
    """Score a trajectory of a BROAD trial on its movement mask.

    BROAD's optical ground truth is already on the IMU clock, sample for sample, and expressed for the IMU
    frame; its world z is up, so the same scores apply (clock offset 0, identity body alignment, previous-frame
    lookup hits each sample's own frame). Heading is not comparable (no magnetometer): use the heading-aligned
    figures.

    Args:
        trial: the BROAD trial.
        q_world_body: (N, 4) wxyz estimate at the trial's IMU samples.
    Returns:
        Scores on the movement samples.
    """
    return score_trajectory(trial.imu.t_s, q_world_body, trial.truth, mask=trial.movement)
