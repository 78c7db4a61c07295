"""Rest (standstill) detection, for the zero-rate pseudo-measurement of the gyro bias."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def detect_rest(
    t_s: ArrayLike,
    omega_body_rad_s: ArrayLike,
    acc_body_g: ArrayLike,
    window_s: float = 0.5,
    max_rate_rad_s: float = 0.04,
    max_acc_std_g: float = 0.02,
    invalid: ArrayLike | None = None,
) -> NDArray[np.bool_]:
    """Samples at rest: in a non-overlapping window of ``window_s`` whose gyro rates all stay within
    ``max_rate_rad_s`` of the rest level and whose accelerometer standard deviation (each axis) stays below
    ``max_acc_std_g``.

    The rest level is what a resting gyro reads, its bias: the median, over the windows whose rates stay within
    ``max_rate_rad_s`` of their own mean and whose accelerometer is still, of those windows' mean rates (zero when
    there are none). A log in rad/s whose gyro still carries a bias (0.03 rad/s, say) then still has its rests,
    which tell the solver that bias; tested against zero, every window failed, and the zero-mean bias prior held
    the bias at zero (ECE276A sets 3, 6, 7 as CSV logs with 0.03 rad/s added: GN heading-aligned 0.7-2 -> 3-7 deg;
    ``benchmarks/csv_gyro_bias.py`` prints the figures now).

    A locked gyro (dropout) reads a constant near zero while the body may move; the accelerometer test and
    ``invalid`` keep such windows out.

    Args:
        t_s: (T,) sample times in s.
        omega_body_rad_s: (T, 3) body rates in rad/s.
        acc_body_g: (T, 3) specific force in g.
        window_s: window length in s.
        max_rate_rad_s: largest |ω| component allowed in a rest window (about the rest level).
        max_acc_std_g: largest per-axis accelerometer standard deviation allowed.
        invalid: (T,) bool, samples that must not count as rest (gyro dropouts, non-finite readings).
    Returns:
        (T,) bool.
    """
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(omega_body_rad_s, dtype=float)
    a = np.asarray(acc_body_g, dtype=float)
    T = t.shape[0]
    rest = np.zeros(T, dtype=bool)
    if T < 2:
        return rest
    n = max(2, int(round(window_s / float(np.median(np.diff(t))))))
    m = T // n
    if m == 0:
        return rest
    bad = ~(np.all(np.isfinite(w), axis=-1) & np.all(np.isfinite(a), axis=-1))
    if invalid is not None:
        bad |= np.asarray(invalid, dtype=bool)
    ww = np.where(np.isfinite(w), w, np.inf)[: m * n].reshape(m, n, 3)
    aa = np.where(np.isfinite(a), a, 0.0)[: m * n].reshape(m, n, 3)
    usable = (aa.std(axis=1).max(axis=-1) < max_acc_std_g) & ~bad[: m * n].reshape(m, n).any(axis=1)
    level = np.zeros(3)
    if usable.any():
        means = ww[usable].mean(axis=1)  # (k, 3)
        flat = np.abs(ww[usable] - means[:, None, :]).max(axis=(1, 2)) < max_rate_rad_s
        if flat.any():
            level = np.median(means[flat], axis=0)
    ok = usable & (np.abs(ww - level).max(axis=(1, 2)) < max_rate_rad_s)
    rest[: m * n] = np.repeat(ok, n)
    return rest
