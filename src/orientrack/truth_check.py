"""Checks of the ground truth before it grades anything: motion-capture glitches, and the truth against the gyro.

Motion capture is not always right. :func:`detect_truth_glitches` finds frames that jump away and back (marker
swaps), which every score leaves out (:func:`truth_without_glitches`). :func:`truth_gyro_disagreement` compares the
truth's rotation over consecutive windows with the IMU's own gyro: where they disagree by degrees
(:func:`flag_truth_windows`) the truth moved without the IMU, and no estimate from this IMU can follow it there.
The scores keep those windows (leaving out what the IMU contradicts would grade the estimate against the IMU);
the check says where they are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack import quat, so3
from orientrack.data import GroundTruth
from orientrack.errors import OrientrackError

Array = NDArray[np.float64]


def finite_frames(R: Array) -> NDArray[np.bool_]:
    """(N,) bool: the frames of an (N, 3, 3) rotation array with no NaN or inf entry."""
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
    ok = finite_frames(R)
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
        R_world_true: (T, 3, 3) truth orientation of the IMU body at the IMU times
            (:func:`orientrack.evaluate.align_truth`, times R_body_truth.T).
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
