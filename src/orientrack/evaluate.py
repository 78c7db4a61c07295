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

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from orientrack import quat, so3
from orientrack.data import BroadTrial, GroundTruth
from orientrack.errors import OrientrackError
from orientrack.truth_check import detect_truth_glitches, finite_frames, truth_without_glitches

Array = NDArray[np.float64]


def align_truth(
    t_s_imu: ArrayLike,
    truth: GroundTruth,
    clock_offset_s: float = 0.0,
    *,
    interpolate: bool = False,
    max_gap_s: float | None = None,
) -> tuple[Array, NDArray[np.bool_]]:
    """Ground-truth orientations at the IMU sample times.

    The truth frame for IMU time t is the latest one at or before t + clock_offset_s (binary search, clamped),
    or with ``interpolate`` the slerp between that frame and the next. A sample is invalid where the frame(s)
    used contain NaN, where t + clock_offset_s lies outside [truth.t_s[0], truth.t_s[-1]], or in a gap of the
    truth's stamps (frames a motion-capture export left out, an occlusion): where the frame used is more than
    ``max_gap_s`` old, or with ``interpolate`` where the two frames are more than ``max_gap_s`` apart (neither the
    held frame nor the slerp across a gap is the truth there). Invalid samples get the identity so downstream
    math never sees NaN. No overlap at all gives an all-False mask (the caller turns it into an error).

    Args:
        t_s_imu: (N,) IMU times, s (IMU clock).
        truth: ground truth, (M,) times on the truth clock and (M, 3, 3) R_world_truth (NaN frames allowed).
        clock_offset_s: truth clock minus IMU clock, s.
        interpolate: slerp between neighbouring truth frames instead of taking the previous one.
        max_gap_s: the longest spacing of truth frames bridged, s (None: :func:`truth_gap_limit_s`).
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
    ok_frame = finite_frames(R_gt) & np.isfinite(t_gt)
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
    gap = truth_gap_limit_s(t_gt) if max_gap_s is None else float(max_gap_s)
    if not interpolate:
        with np.errstate(invalid="ignore"):
            valid = in_span & ok_frame[idx] & (tq - t_gt[idx] <= gap)
        out[valid] = R_gt[idx[valid]]
        return out, valid
    nxt = np.minimum(idx + 1, t_gt.shape[0] - 1)
    valid = in_span & ok_frame[idx] & ok_frame[nxt]
    valid &= np.where(valid, t_gt[nxt] - t_gt[idx], np.inf) <= gap
    if np.any(valid):
        i0, i1 = idx[valid], nxt[valid]
        span = t_gt[i1] - t_gt[i0]
        tau = np.where(span > 0, (tq[valid] - t_gt[i0]) / np.where(span > 0, span, 1.0), 0.0)
        q0 = quat.from_matrix(R_gt[i0])
        q1 = quat.from_matrix(R_gt[i1])
        out[valid] = quat.to_matrix(quat.slerp(q0, q1, np.clip(tau, 0.0, 1.0)))
    return out, valid


def truth_gap_limit_s(t_s: ArrayLike) -> float:
    """The longest spacing of truth frames :func:`align_truth` bridges by default: 5 nominal frame periods (the
    median spacing), at least 50 ms (ECE276A VICON at 100 Hz has frames up to 32 ms apart, late stamps; BROAD at
    286 Hz none over 3.5 ms, so neither has a gap by this rule).

    Args:
        t_s: (M,) truth stamps, s (non-finite ones ignored).
    Returns:
        The limit, s.
    """
    t = np.asarray(t_s, dtype=float)
    d = np.diff(t[np.isfinite(t)])
    d = d[d > 0]
    return max(0.05, 5.0 * float(np.median(d))) if d.size else 0.05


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


def tilt_heading_sigma(R_world_body: ArrayLike, cov_body: ArrayLike) -> tuple[Array, Array]:
    """Tilt and heading standard deviations of orientations with covariances in their body axes.

    A body-frame perturbation δ (R exp(δ^)) is the world-frame rotation R δ; its components about the world's
    horizontal axes tilt the body (the tilt error of :func:`tilt_error`, to first order, is their norm), the one
    about world z turns its heading.

    Args:
        R_world_body: (..., 3, 3) orientations.
        cov_body: (..., 3, 3) covariances of the right perturbation, rad² (``SolveResult.orientation_cov``).
    Returns:
        (sigma_tilt, sigma_heading), each (...,) rad: sqrt of the world covariance's horizontal trace, and
        sqrt of its z-z entry.
    """
    R = np.asarray(R_world_body, dtype=float)
    cov = np.asarray(cov_body, dtype=float)
    world = R @ cov @ np.swapaxes(R, -1, -2)
    tilt = np.sqrt(np.clip(world[..., 0, 0] + world[..., 1, 1], 0.0, None))
    return tilt, np.sqrt(np.clip(world[..., 2, 2], 0.0, None))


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
    return _best_heading(_relative(R_est[m], R_true[m]))


def _relative(R_est: Array, R_true: Array) -> Array:
    """N = R_est R_true^T per sample, component-major: (3, 3, K), N[i, j] a contiguous (K,) array.

    The error rotation R_true^T Rz(ψ) R_est is similar to Rz(ψ) N (conjugate by R_true), so every heading-turned
    angle error comes from N without another 3x3 product.
    """
    return np.ascontiguousarray(np.einsum("nij,nkj->ikn", R_est, R_true))


def _turned_angle(N: Array, psi: float) -> Array:
    """Angle of Rz(ψ) N per sample (= the angle error of Rz(ψ) R_est against R_true), via atan2 as so3.angle.

    Args:
        N: (3, 3, K) from :func:`_relative`.
        psi: heading turn, rad.
    Returns:
        (K,) angles in rad, in [0, π].
    """
    c, s = math.cos(psi), math.sin(psi)
    n0, n1, n2 = N  # rows, each (3, K)
    m0, m1 = c * n0 - s * n1, s * n0 + c * n1  # rows of Rz(ψ) N; the third is N's
    trace = m0[0] + m1[1] + n2[2]
    wx, wy, wz = n2[1] - m1[2], m0[2] - n2[0], m1[0] - m0[1]
    return np.arctan2(0.5 * np.sqrt(wx * wx + wy * wy + wz * wz), 0.5 * (trace - 1.0))


def _best_heading(N: Array) -> float:
    """best_heading_offset's search on N (:func:`_relative`, (3, 3, K)) of the samples to fit: ψ in (-π, π]."""
    # tr(R_true^T Rz(ψ) R_est) = tr(Rz(ψ) N): cos ψ (N00 + N11) + sin ψ (N01 - N10) + N22, so each evaluation of
    # the objective is a few passes over the samples, not a batch of 3x3 products. The chordal start:
    # argmin_ψ Σ ||Rz(ψ) R_est - R_true||_F² = argmax tr(Rz(ψ) M), M = Σ N, at ψ0 = atan2(M01 - M10, M00 + M11).
    a, b, c = N[0, 0] + N[1, 1], N[0, 1] - N[1, 0], N[2, 2] - 1.0
    psi0 = float(np.arctan2(b.sum(), a.sum()))

    def mean_sq(psi: float) -> float:
        cos_theta = np.clip(0.5 * (math.cos(psi) * a + math.sin(psi) * b + c), -1.0, 1.0)
        return float(np.mean(np.arccos(cos_theta) ** 2))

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
            truth's span or in a gap of its stamps, non-finite estimates).
        skipped_nan_truth: of those, samples whose truth frame is NaN.
        skipped_glitch_truth: of those, samples whose truth frame is a motion-capture glitch
            (:func:`orientrack.truth_check.detect_truth_glitches`).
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
    valid = np.asarray(valid, dtype=bool) & finite_frames(R_est) & finite_frames(R_true)
    n = R_est.shape[0]
    if not np.any(valid):
        raise OrientrackError(
            "expected estimate and ground truth to overlap in time with finite frames, got no valid sample "
            "(check the clock offset and the truth file)"
        )
    Re, Rt = R_est[valid], R_true[valid]
    N = _relative(Re, Rt)

    theta_raw = _turned_angle(N, 0.0)
    tilt = tilt_error(Re, Rt)
    # The heading of the first scored sample (the chordal start of that one sample: M = N[0]).
    psi_start = float(np.arctan2(N[0, 1, 0] - N[1, 0, 0], N[0, 0, 0] + N[1, 1, 0]))
    theta_start = _turned_angle(N, psi_start)
    psi = _best_heading(N)
    theta_aligned = _turned_angle(N, psi)

    in_drop = np.zeros(n, dtype=bool)
    for s, e in dropouts or []:
        in_drop[max(int(s), 0) : max(int(e), 0)] = True
    seg_id = np.cumsum(np.diff(np.concatenate([[0], in_drop.astype(np.int8)])) == -1)  # bumps after a dropout
    drop_v, seg_v = in_drop[valid], seg_id[valid]
    errs = [tilt[drop_v]]
    segments = 0
    for k in np.unique(seg_v[~drop_v]):
        sel = ~drop_v & (seg_v == k)
        N_k = N[:, :, sel]
        errs.append(_turned_angle(N_k, _best_heading(N_k)))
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
        dropout_samples=int(drop_v.sum()),
        segments=segments,
        clock_offset_s=float(clock_offset_s),
    )


@dataclass(frozen=True)
class TruthAtSamples:
    """The ground truth put on the IMU samples once, to score any number of estimates of them.

    Attributes:
        R_world_true: (N, 3, 3) true R_world_body of the IMU body at each sample (meaningless where not valid).
        valid: (N,) bool, samples inside the mask with a usable truth frame.
        mask: (N,) bool, the samples asked for.
        nan_truth: samples in the mask whose truth frame is NaN inside the truth's span (glitches excluded).
        glitch_truth: samples in the mask whose truth frame is a motion-capture glitch.
        clock_offset_s: truth clock minus IMU clock, s.
    """

    R_world_true: Array
    valid: NDArray[np.bool_]
    mask: NDArray[np.bool_]
    nan_truth: int
    glitch_truth: int
    clock_offset_s: float


def truth_at_samples(
    t_s: ArrayLike,
    truth: GroundTruth,
    *,
    clock_offset_s: float = 0.0,
    R_body_truth: ArrayLike | None = None,
    mask: ArrayLike | None = None,
    interpolate: bool = False,
    reject_truth_glitches: bool = True,
    max_truth_gap_s: float | None = None,
) -> TruthAtSamples:
    """The truth orientation of the IMU body at the IMU times: what :func:`score_trajectory` compares against.

    R_world_truth(t + clock_offset_s) @ R_body_truth.T (see the module docstring). Samples outside ``mask``, with
    NaN truth or outside the truth's time span are not valid (counted, never a crash); no valid sample at all
    raises OrientrackError.

    Args:
        t_s: (N,) IMU times, s.
        truth: ground truth of the tracked body.
        clock_offset_s: truth clock minus IMU clock, s.
        R_body_truth: (3, 3) truth-body -> IMU-body rotation (None: identity).
        mask: (N,) bool, samples to score (e.g. BROAD's movement mask); default all.
        interpolate: slerp the truth between frames instead of the closest-in-the-past rule.
        reject_truth_glitches: skip (and count) truth frames flagged by
            :func:`orientrack.truth_check.detect_truth_glitches`.
        max_truth_gap_s: truth frames further apart are a gap, not bridged (None: :func:`truth_gap_limit_s`).
    Returns:
        TruthAtSamples.
    """
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1:
        raise OrientrackError(f"expected t_s (N,), got {t.shape}")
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
    R_world_truth, valid = align_truth(
        t, truth, clock_offset_s, interpolate=interpolate, max_gap_s=max_truth_gap_s
    )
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
    # Count why samples are skipped: NaN truth frames within the span are "nan truth".
    _, valid_ignoring_nan = align_truth(
        t,
        GroundTruth(truth.t_s, np.nan_to_num(np.asarray(truth.R_world_body, float)), truth.source),
        clock_offset_s,
        interpolate=interpolate,
        max_gap_s=max_truth_gap_s,
    )
    nan_truth = m & valid_ignoring_nan & ~valid  # glitch frames included; subtracted here
    return TruthAtSamples(
        R_world_true=R_world_true,
        valid=m & valid,
        mask=m,
        nan_truth=max(int(nan_truth.sum()) - n_glitch, 0),
        glitch_truth=n_glitch,
        clock_offset_s=float(clock_offset_s),
    )


def score_at_samples(
    q_world_body: ArrayLike, truth: TruthAtSamples, *, dropouts: list[tuple[int, int]] | None = None
) -> Scores:
    """Score an estimate at the IMU samples against the truth put there by :func:`truth_at_samples`.

    Args:
        q_world_body: (N, 4) wxyz estimated orientation of the IMU body (non-finite rows are skipped).
        truth: the truth at the same N samples.
        dropouts: [start, end) sample ranges of gyro dropouts (for rms_segment_aligned_deg).
    Returns:
        Scores.
    """
    q = np.asarray(q_world_body, dtype=float)
    n = truth.mask.shape[0]
    if q.shape != (n, 4):
        raise OrientrackError(f"expected q_world_body of shape ({n}, 4), got {q.shape}")
    finite_q = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(np.where(np.isfinite(q), q, 0), axis=1) > 0)
    R_est = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    R_est[finite_q] = quat.to_matrix(quat.normalize(q[finite_q]))
    use = truth.valid & finite_q
    if not np.any(use):
        raise OrientrackError(
            "expected at least one scorable sample (mask, truth and estimate all valid), got none"
        )
    scores = score_rotations(
        R_est,
        truth.R_world_true,
        use,
        dropouts=dropouts,
        skipped_nan_truth=truth.nan_truth,
        clock_offset_s=truth.clock_offset_s,
    )
    return _replace_skipped(scores, int(truth.mask.sum() - use.sum()), truth.glitch_truth)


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
    max_truth_gap_s: float | None = None,
) -> Scores:
    """Score an estimated trajectory against ground truth: :func:`truth_at_samples`, then
    :func:`score_at_samples` (to score several estimates of one recording, call those two, the first once).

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
        reject_truth_glitches: skip (and count) truth frames flagged by
            :func:`orientrack.truth_check.detect_truth_glitches`.
        max_truth_gap_s: truth frames further apart are a gap, not bridged (None: :func:`truth_gap_limit_s`).
    Returns:
        Scores.
    """
    t = np.asarray(t_s, dtype=float)
    q = np.asarray(q_world_body, dtype=float)
    if t.ndim != 1 or q.shape != (t.shape[0], 4):
        raise OrientrackError(f"expected t_s (N,) and q_world_body (N, 4), got {t.shape} and {q.shape}")
    at_samples = truth_at_samples(
        t,
        truth,
        clock_offset_s=clock_offset_s,
        R_body_truth=R_body_truth,
        mask=mask,
        interpolate=interpolate,
        reject_truth_glitches=reject_truth_glitches,
        max_truth_gap_s=max_truth_gap_s,
    )
    return score_at_samples(q, at_samples, dropouts=dropouts)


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
