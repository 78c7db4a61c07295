"""Whether a calibrated log's units are what its columns say, from the log alone.

A CSV log names its units in its header (``gx_rad_s``, ``ax_g``, ...); a column in another unit than its name says
runs without complaint and gives nonsense (ECE276A-like synthetic log, GN heading-aligned RMS 0.65 deg; its
specific force in m/s² under ``ax_g``: 122 deg; its rates in deg/s under ``gx_rad_s``: 111 deg). Two checks that
need no reference:

* the accelerometer: gravity dominates the specific force on average, so its median magnitude is near 1 g
  (9.81 of it means m/s² read as g);
* the gyro: over short windows its integral must turn the accelerometer's gravity direction as the accelerometer
  sees it turn. Rates 57.3 times too large (deg/s read as rad/s) or too small miss that by far more than the right
  unit does.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from orientrack import quat
from orientrack.calibration import check_imu_samples
from orientrack.conventions import G_M_S2
from orientrack.data import ImuSamples
from orientrack.trajectory.integrate import integrate_gyro

Array = NDArray[np.float64]

DEG = 180.0 / np.pi
GYRO_SCALES = {"as given": 1.0, "deg/s read as rad/s": 1.0 / DEG, "rad/s read as deg/s": DEG}


def acc_unit_warning(imu: ImuSamples) -> str | None:
    """A message when the accelerometer's median magnitude is not near 1 g (None when it is).

    Args:
        imu: the log (acc_body_g in what should be g).
    Returns:
        The message, or None.
    """
    _, _, acc = check_imu_samples(imu)
    m = float(np.median(np.linalg.norm(acc, axis=1)))
    if 0.5 <= m <= 2.0:
        return None
    if abs(m / G_M_S2 - 1.0) < 0.2:
        hint = "m/s² read as g"
    elif abs(m * G_M_S2 - 1.0) < 0.2:
        hint = "g read as m/s²"
    else:
        hint = "another unit"
    return f"the specific force's median magnitude is {m:.3g} g, where gravity alone gives 1 g: {hint}?"


def _window_misses(
    imu: ImuSamples, window_s: float
) -> tuple[Array, dict[str, Array], NDArray[np.bool_]] | None:
    """Over windows of ``window_s``: the accelerometer's gravity direction's turn (deg), for each candidate unit of
    :data:`GYRO_SCALES` the angle by which the gravity direction its start predicts through the integrated rates
    misses the one measured at its end (deg), and which windows count (both ends within 10 % of the median specific
    force: mostly gravity there, not translations or taps). None for a log of under 4 samples or 10 windows."""
    t, omega, acc = check_imu_samples(imu)
    n = len(t)
    if n < 4:
        return None
    step = max(int(round(window_s / float(np.median(np.diff(t))))), 1)
    a0 = np.arange(0, n - step, step)
    if a0.size < 10:
        return None
    norm = np.linalg.norm(acc, axis=1)
    g = acc / np.maximum(norm, 1e-12)[:, None]
    ok = np.isfinite(g).all(axis=1) & (np.abs(norm / max(float(np.median(norm)), 1e-12) - 1.0) < 0.1)
    turn = np.degrees(np.arccos(np.clip(np.sum(g[a0] * g[a0 + step], axis=1), -1.0, 1.0)))
    w = np.where(np.isfinite(omega), omega, 0.0)
    misses: dict[str, Array] = {}
    for name, s in GYRO_SCALES.items():
        q = integrate_gyro(t, s * w)
        rel = quat.multiply(quat.conjugate(q[a0]), q[a0 + step])  # body at the end, in the body at the start
        predicted = quat.rotate(quat.conjugate(rel), g[a0])  # the start's gravity seen from the end's body
        cos = np.clip(np.sum(predicted * g[a0 + step], axis=1), -1.0, 1.0)
        misses[name] = np.degrees(np.arccos(cos))
    return turn, misses, ok[a0] & ok[a0 + step]


def gyro_scale_errors_deg(imu: ImuSamples, window_s: float = 0.2) -> dict[str, float]:
    """For each candidate unit of :data:`GYRO_SCALES`, how far the gyro's turn over short windows misses the
    accelerometer's: the median angle between the gravity direction measured at a window's end and the one its
    start predicts through the integrated rates (degrees), over the windows whose ends read within 10 % of the
    median specific force (mostly gravity there).

    Args:
        imu: the log.
        window_s: window length, s.
    Returns:
        {candidate: median miss, deg}; empty when the log is too short or never turns.
    """
    found = _window_misses(imu, window_s)
    if found is None:
        return {}
    _, misses, use = found
    return {name: float(np.median(miss[use])) if use.any() else float("nan") for name, miss in misses.items()}


TURN_MIN_DEG = 3.0
"""Windows of :func:`gyro_turn_relative_misses` whose gravity direction turns by at least this much (deg)."""


def gyro_turn_relative_misses(imu: ImuSamples, window_s: float = 0.2) -> dict[str, float]:
    """For each candidate unit of :data:`GYRO_SCALES`, the median over the windows where the accelerometer's
    gravity direction turns by :data:`TURN_MIN_DEG` or more of the miss (as in :func:`gyro_scale_errors_deg`) over
    that turn: about 0.2-0.6 where the rates are in their unit and the body rotates, about 1 for rates 57.3 times too
    small (they explain none of the turn), more for rates 57.3 times too large. Unlike the median miss over every
    window, which rests and slow turns dominate, this tells rates too small by that factor from the right ones.

    Args:
        imu: the log.
        window_s: window length, s.
    Returns:
        {candidate: median relative miss}; empty when fewer than 10 windows turn.
    """
    found = _window_misses(imu, window_s)
    if found is None:
        return {}
    turn, misses, use = found
    use = use & (turn >= TURN_MIN_DEG)
    if use.sum() < 10:
        return {}
    return {name: float(np.median(miss[use] / turn[use])) for name, miss in misses.items()}


def _better_unit(scores: dict[str, float], floor: float, ratio: float) -> tuple[float, str, float] | None:
    """(the score as given, the best other unit, its score) when that unit scores under ``ratio`` times the given
    unit's and the given one exceeds ``floor``; else None."""
    given = scores.get("as given", float("nan"))
    others = {k: v for k, v in scores.items() if k != "as given" and np.isfinite(v)}
    if not others or not np.isfinite(given):
        return None
    best = min(others, key=lambda k: others[k])
    return (given, best, others[best]) if given > floor and others[best] < ratio * given else None


def gyro_unit_warning(imu: ImuSamples) -> str | None:
    """A message when the rates turn the gravity direction far better in another unit (None otherwise).

    Args:
        imu: the log (omega_body_rad_s in what should be rad/s).
    Returns:
        The message, or None.
    """
    found = _better_unit(gyro_scale_errors_deg(imu), 3.0, 0.3)
    if found is not None:
        given, best, other = found
        return (
            f"the rates turn the accelerometer's gravity direction with a median miss of {given:.1f} deg per "
            f"{0.2:g} s, {other:.1f} deg if they were {best.split(' read as ')[0]}: {best}?"
        )
    # Rates too small by 57.3 miss nearly all of every turn, which the median over all windows can hide.
    found = _better_unit(gyro_turn_relative_misses(imu), 0.6, 0.5)
    if found is not None:
        given, best, other = found
        return (
            f"where the accelerometer's gravity direction turns, the rates miss a median {100 * given:.0f} % of "
            f"the turn, {100 * other:.0f} % if they were {best.split(' read as ')[0]}: {best}?"
        )
    return None
