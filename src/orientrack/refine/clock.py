"""The camera's clock against the IMU's, from the frames themselves: ``--time-offset-s auto``.

A video's stamps start at 0, an IMU logger's at its own epoch: the offset between them is rarely known. The body's
rotation rate is seen twice: by the gyro (or a trajectory estimated from it) and by the frames, whose consecutive
pairs turn by the rotation that matches their features (rotation-only RANSAC, :func:`~orientrack.refine.match_pair`).
Rate *magnitudes* do not depend on the camera's mounting, so the offset is where the two rate series correlate best:
a coarse search over every offset that keeps half the frames inside the trajectory (half of those it can hold,
for a camera that ran longer than the IMU), then a fine one, then a parabola through the peak.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack import quat
from orientrack.errors import OrientrackError
from orientrack.refine.features import detect, match_pair

Array = NDArray[np.float64]


class FrameLookup(Protocol):
    """Frames read one at a time, ``frames[k]`` an (H, W, 3) uint8 image (a stack, or a few of its frames)."""

    def __getitem__(self, k: int) -> NDArray[np.uint8]: ...


MIN_CORRELATION = 0.6
"""Below this peak correlation the estimate is refused: the frames' motion does not single out one offset."""


@dataclass(frozen=True)
class ClockOffset:
    """The estimated camera-IMU time offset.

    Attributes:
        offset_s: added to the camera's times to put them on the IMU's clock, s.
        correlation: Pearson correlation of the two rate magnitudes at that offset.
        pairs: frame pairs whose rotation was measured and used.
        pairs_left_out: measured pairs left out as wild (:func:`_wild_pairs`).
    """

    offset_s: float
    correlation: float
    pairs: int
    pairs_left_out: int = 0


def pair_starts(n_frames: int, max_pairs: int = 300) -> NDArray[np.int64]:
    """The first frames of the consecutive pairs :func:`camera_rates` measures: at most ``max_pairs``, evenly spread
    over ``n_frames`` (>= 2) frames."""
    return np.unique(np.linspace(0, n_frames - 2, min(max_pairs, n_frames - 1)).round().astype(np.int64))


def camera_rates(
    images: NDArray[np.uint8] | FrameLookup, t_s: ArrayLike, K_matrix: ArrayLike, max_pairs: int = 300
) -> tuple[Array, Array]:
    """Rotation rate magnitudes seen by consecutive frame pairs (at most ``max_pairs``, evenly spread).

    Args:
        images: (K, H, W, 3) uint8 pinhole frames (or anything whose ``images[k]`` is frame k: only the frames of
            :func:`pair_starts`' pairs are read).
        t_s: (K,) their times, s (any clock).
        K_matrix: (3, 3) intrinsics.
        max_pairs: pairs measured.
    Returns:
        (t_mid (M,), rate_rad_s (M,)): each pair's mid time and |rotation angle| / interval (NaN where the pair did
        not match).
    """
    t = np.asarray(t_s, dtype=float)
    n = len(t)
    if n < 2:
        raise OrientrackError(f"expected at least 2 camera frames to measure their rotation, got {n}")
    starts = pair_starts(n, max_pairs)
    rates = np.full(len(starts), np.nan)
    rng = np.random.default_rng(0)
    for m, k in enumerate(starts.tolist()):
        pair = match_pair(detect(images[k]), detect(images[k + 1]), K_matrix, K_matrix, k, k + 1, rng=rng)
        dt = t[k + 1] - t[k]
        if pair is not None and dt > 0:
            rates[m] = float(np.linalg.norm(quat.to_rotvec(quat.from_matrix(pair.R_cj_ci)))) / dt
    return 0.5 * (t[starts] + t[starts + 1]), rates


def trajectory_rates(t_s: ArrayLike, q_world_body: ArrayLike, window_s: float) -> tuple[Array, Array]:
    """A trajectory's rotation rate as a frame pair sees it: the angle between its orientations ``window_s`` apart
    (slerped), over ``window_s``, on a grid of about a quarter window (at most the trajectory's own step).

    Not from consecutive samples: a motion capture's stamps jitter and its orientations carry noise, and rates over
    one frame interval of it spike where two frames come close (ECE276A set 1's VICON: correlation with the frames'
    rates 0.11 that way, 1.00 this way).

    Args:
        t_s: (N,) times, s.
        q_world_body: (N, 4) wxyz.
        window_s: the frame pairs' interval, s.
    Returns:
        (t (M,), rate_rad_s (M,)).
    """
    t = np.asarray(t_s, dtype=float)
    q = quat.normalize(np.asarray(q_world_body, dtype=float))
    h = 0.5 * window_s
    step = min(float(np.median(np.diff(t))), window_s / 4)
    grid = np.arange(t[0] + h, t[-1] - h, step)
    a, b = quat.interpolate(t, q, grid - h), quat.interpolate(t, q, grid + h)
    return grid, quat.angle_between(a, b) / window_s


def _rate_over(t: Array, omega: Array, window_s: float) -> Array:
    """|mean rate| over a centred window of ``window_s`` (a frame pair's turn over its interval); NaN near any
    unknown sample."""
    n = 2 * int(round(window_s / float(np.median(np.diff(t))) / 2)) + 1  # odd: centred on its sample (an even
    kernel = np.ones(n) / n  # window's "same" convolution lags half a sample, a bias of half the IMU period)
    mean = np.stack([np.convolve(omega[:, a], kernel, mode="same") for a in range(3)], axis=1)
    return np.linalg.norm(mean, axis=1)


def _correlation(t_cam: Array, c: Array, t_traj: Array, g: Array, offsets: Array) -> Array:
    """Pearson correlation of the camera rates c at t_cam + offset with the reference rates g, per offset (NaN
    where fewer than half the pairs, or of those the reference's span can hold, fall where g is known)."""
    out = np.full(len(offsets), np.nan)
    # Half the pairs, or half of those a trajectory shorter than the camera's run can hold.
    fits = min(1.0, (t_traj[-1] - t_traj[0]) / max(t_cam[-1] - t_cam[0], 1e-9))
    need = max(5, int(0.5 * fits * len(t_cam)))
    for i, d in enumerate(offsets.tolist()):
        t = t_cam + d
        b = np.interp(t, t_traj, g)  # NaN next to an unknown rate (a gyro dropout): that pair is left out
        inside = (t >= t_traj[0]) & (t <= t_traj[-1]) & np.isfinite(b)
        if inside.sum() < need:
            continue
        a, b = c[inside], b[inside]
        sa, sb = a.std(), b.std()
        if sa > 0 and sb > 0:
            out[i] = float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))
    return out


WILD_SIGMAS = 6.0
"""A pair whose rate is this many robust standard deviations off the reference's, or its neighbours', is left out
(a wild pair)."""
WILD_FLOOR_RAD_S = 0.05
"""The least standard deviation of those tests, rad/s: a smooth log's rates scatter less, and its few sharp turns
(the magnitude's kink where the rate passes zero) would look wild; a jump or a false match is off by 1 rad/s or
more."""


def _wild(res: Array) -> NDArray[np.bool_]:
    """Residuals (rad/s) beyond :data:`WILD_SIGMAS` times their robust scale: 1.4826 times their median absolute
    deviation, at least :data:`WILD_FLOOR_RAD_S`."""
    dev = np.abs(res - np.median(res))
    return dev > WILD_SIGMAS * max(1.4826 * float(np.median(dev)), WILD_FLOOR_RAD_S)


MIN_MATCHED_PAIRS = 10
"""The least number of matched consecutive frame pairs the camera's clock is estimated from."""


def _spikes(c: Array) -> NDArray[np.bool_]:
    """Rates far from their neighbours' (:func:`_wild` of each rate's difference from the median of the (up to)
    two rates on either side)."""
    n = len(c)
    if n < 10:
        return np.zeros(n, bool)
    pad = np.concatenate([np.full(2, np.nan), c, np.full(2, np.nan)])
    near = np.stack([pad[k : k + n] for k in (0, 1, 3, 4)])
    return _wild(c - np.nanmedian(near, axis=0))


def _wild_pairs(t_cam: Array, c: Array, t_traj: Array, g: Array, offset_s: float) -> NDArray[np.bool_]:
    """Pairs whose rate c is far from the reference's g at t_cam + offset_s (:func:`_wild` of their difference:
    both are rates in rad/s); pairs the reference does not cover are kept."""
    b = np.interp(t_cam + offset_s, t_traj, g)
    inside = (t_cam + offset_s >= t_traj[0]) & (t_cam + offset_s <= t_traj[-1]) & np.isfinite(b)
    wild = np.zeros(len(c), bool)
    if inside.sum() >= 10:
        wild[inside] = _wild(c[inside] - b[inside])
    return wild


def estimate_time_offset(
    images: NDArray[np.uint8] | FrameLookup,
    cam_t_s: ArrayLike,
    K_matrix: ArrayLike,
    ref_t_s: ArrayLike,
    *,
    omega_rad_s: ArrayLike | None = None,
    q_world_body: ArrayLike | None = None,
    max_pairs: int = 300,
) -> ClockOffset:
    """The offset that puts the camera's times on the IMU's clock (see the module docstring).

    Args:
        images: (K, H, W, 3) uint8 pinhole frames (or a :class:`FrameLookup` of them: only the measured pairs' frames
            are read).
        cam_t_s: (K,) frame times on the camera's clock, s.
        K_matrix: (3, 3) intrinsics.
        ref_t_s: (N,) the reference's times on the IMU's clock, s.
        omega_rad_s: (N, 3) the calibrated gyro's rates (NaN where not known, a dropout; each at the middle of the
            interval it describes), or
        q_world_body: (N, 4) a trajectory (:func:`trajectory_rates`): exactly one of the two.
        max_pairs: frame pairs measured.
    Returns:
        ClockOffset.
    Raises:
        OrientrackError: too few pairs matched, or no offset where the rates correlate (peak below
            :data:`MIN_CORRELATION`): the frames do not tell the offset.
    """
    t_mid, c = camera_rates(images, cam_t_s, K_matrix, max_pairs)
    ok = np.isfinite(c)
    if ok.sum() < MIN_MATCHED_PAIRS:
        raise OrientrackError(
            f"expected at least {MIN_MATCHED_PAIRS} pairs of consecutive frames whose features match, to measure "
            f"the camera's rotation against the IMU's; {int(ok.sum())} of {len(c)} pairs did: give --time-offset-s"
        )
    frame_dt = float(np.median(np.diff(np.asarray(cam_t_s, dtype=float))))
    return offset_from_rates(
        t_mid[ok], c[ok], frame_dt, ref_t_s, omega_rad_s=omega_rad_s, q_world_body=q_world_body
    )


def offset_from_rates(
    t_mid_s: ArrayLike,
    rate_rad_s: ArrayLike,
    window_s: float,
    ref_t_s: ArrayLike,
    *,
    omega_rad_s: ArrayLike | None = None,
    q_world_body: ArrayLike | None = None,
) -> ClockOffset:
    """:func:`estimate_time_offset` from measured rate magnitudes: the offset that puts times ``t_mid_s`` on the
    reference's clock, where the rates correlate best with the reference's over the same window (wild pairs left
    out, :func:`_wild_pairs`).

    Args:
        t_mid_s: (M,) the middle times of the intervals whose mean rate magnitude was measured, s.
        rate_rad_s: (M,) those magnitudes (finite).
        window_s: the intervals' length, s (a frame interval).
        ref_t_s, omega_rad_s, q_world_body: the reference, as for :func:`estimate_time_offset`.
    Returns:
        ClockOffset.
    Raises:
        OrientrackError: no offset where the rates correlate (peak below :data:`MIN_CORRELATION`).
    """
    t_mid, c = np.asarray(t_mid_s, dtype=float), np.asarray(rate_rad_s, dtype=float)
    frame_dt = float(window_s)
    if (omega_rad_s is None) == (q_world_body is None):
        raise OrientrackError("expected the reference as gyro rates or as a trajectory, one of the two")
    if q_world_body is not None:
        t_traj, g = trajectory_rates(ref_t_s, q_world_body, frame_dt)
    else:
        t_traj = np.asarray(ref_t_s, dtype=float)
        g = _rate_over(t_traj, np.asarray(omega_rad_s, dtype=float), frame_dt)
    lo, hi = t_traj[0] - t_mid[-1], t_traj[-1] - t_mid[0]  # any overlap (the correlation asks for enough)
    coarse = np.arange(lo, hi + frame_dt / 4, frame_dt / 4)
    r = _correlation(t_mid, c, t_traj, g, coarse)
    if not np.isfinite(r).any():
        raise OrientrackError(
            "expected camera frames that overlap the trajectory in time, got none at any offset"
        )
    best = coarse[int(np.nanargmax(r))]
    # A few wild pairs (a frame that jumps, a false match) outweigh hundreds in a Pearson correlation: leave out
    # the pairs far off their neighbours' rate or the reference's at the coarse peak, and search again without
    # them. (Their neighbours' too: a spike next to the end of the reference's span makes the offsets that push
    # it out of the span look best, and there the reference cannot tell it.)
    wild = _spikes(c) | _wild_pairs(t_mid, c, t_traj, g, best)
    left_out = 0
    if wild.any() and (~wild).sum() >= 10:
        t_mid, c, left_out = t_mid[~wild], c[~wild], int(wild.sum())
        r = _correlation(t_mid, c, t_traj, g, coarse)
        if np.isfinite(r).any():
            best = coarse[int(np.nanargmax(r))]
    step = float(np.median(np.diff(t_traj))) / 2
    fine = np.arange(best - frame_dt / 2, best + frame_dt / 2 + step, step)
    rf = _correlation(t_mid, c, t_traj, g, fine)
    i = int(np.nanargmax(rf))
    offset = float(fine[i])
    if 0 < i < len(fine) - 1 and np.all(np.isfinite(rf[i - 1 : i + 2])):
        denom = rf[i - 1] - 2 * rf[i] + rf[i + 1]
        if denom < 0:
            offset += 0.5 * step * float(rf[i - 1] - rf[i + 1]) / float(denom)
    peak = float(rf[i])
    if peak < MIN_CORRELATION:
        raise OrientrackError(
            f"expected the frames' rotation rate to follow the IMU's at some offset, got a best correlation of "
            f"{peak:.2f} (at {offset:+.3f} s): give --time-offset-s"
        )
    return ClockOffset(offset, peak, len(c), left_out)
