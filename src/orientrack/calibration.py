"""Raw 10-bit ADC counts -> physical units: datasheet conversion, the initial static interval, biases.

The conversion follows the ECE276A IMU reference (ADC 10-bit, Vref 3.3 V):
``value = (raw - bias) * Vref / adc_max / sensitivity``. The accelerometer is an ADXL335 (300 mV/g typical at
3 V supply, ratiometric, so nearer 330 mV/g at 3.3 V); the gyros are an LPR530AL (x, y) and LY530ALH (z) whose
4x outputs give 3.33 mV/(deg/s). Biases come from the initial static interval: the gyro bias is the mean
raw rate there; the accelerometer bias is the mean minus the reading of +1 g along body z (the rig is assumed
level at rest).

A :class:`Calibration` holds everything :func:`apply_calibration` needs: per-axis accelerometer scales, a 3x3
gyro matrix (diagonal for the datasheet; a full scale / misalignment matrix when learned from motion capture,
see :mod:`orientrack.calibration_fit`) and both biases in counts.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from orientrack.data import ImuSamples, RawImu
from orientrack.errors import OrientrackError

Array = NDArray[np.float64]

_GRAVITY_BODY_AT_REST_G = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class DatasheetParams:
    """Sensor constants from the datasheets (ECE276A IMU reference).

    Attributes:
        vref_v: ADC reference voltage, V.
        adc_max: full-scale ADC count (10-bit: 1023).
        acc_sensitivity_v_per_g: ADXL335 sensitivity, V/g (300 mV/g typical; ~330-335 mV/g at 3.3 V).
        gyro_sensitivity_v_per_dps: gyro 4x-output sensitivity, V/(deg/s).
    """

    vref_v: float = 3.3
    adc_max: float = 1023.0
    acc_sensitivity_v_per_g: float = 0.300
    gyro_sensitivity_v_per_dps: float = 3.33e-3

    @property
    def acc_scale_g_per_count(self) -> float:
        """Vref / adc_max / sensitivity, in g per count."""
        return self.vref_v / self.adc_max / self.acc_sensitivity_v_per_g

    @property
    def acc_zero_g_counts(self) -> Array:
        """(3,) the accelerometer's 0 g output in the RawImu layout: half the supply, adc_max / 2 (the ADXL335 is
        ratiometric), x and y sign-flipped as the ECE276A files store them."""
        return np.array([-1.0, -1.0, 1.0]) * self.adc_max / 2.0

    @property
    def gyro_scale_rad_s_per_count(self) -> float:
        """Vref / adc_max / sensitivity converted to rad/s per count."""
        return float(np.deg2rad(self.vref_v / self.adc_max / self.gyro_sensitivity_v_per_dps))


@dataclass(frozen=True)
class StaticInterval:
    """The initial interval at rest, samples [0, n_samples).

    Attributes:
        n_samples: number of samples in the interval (at least 1).
        duration_s: t_s[n_samples - 1] - t_s[0] plus one median sample period, s.
        capped: True if the interval hit the maximum duration (the body may have rested longer).
        minimal: True if no interval at rest was found and a minimal window was used instead (a warning was
            issued; biases from it are unreliable).
        gyro_rest: with ``minimal``, the samples [start, end) the gyro bias is taken from instead: the longest
            rest later in the recording, else the rest before the first motion if it lasts
            :data:`MIN_START_REST_S` (None: neither; the minimal window's mean is used). The accelerometer bias
            stays with the window at the start, where the body is assumed level.
        gyro_bias_at_rest: False when the gyro bias comes from samples in motion (``minimal`` and no rest at
            all): it is then off by their mean rate, and the solvers' prior on the bias correction is widened
            (:data:`orientrack.presets.BIAS_PRIOR_UNMEASURED_RAD_S`).
    """

    n_samples: int
    duration_s: float
    capped: bool
    minimal: bool = False
    gyro_rest: tuple[int, int] | None = None
    gyro_bias_at_rest: bool = True


MIN_START_REST_S = 0.1
"""A rest before the first motion shorter than the minimal window, but at least this long, gives the gyro bias
(:func:`detect_static_interval`)."""


@dataclass(frozen=True)
class Calibration:
    """Everything needed to turn raw counts into physical units.

    omega_body_rad_s = gyro_matrix_rad_s_per_count @ (gyro_counts - gyro_bias_counts);
    acc_body_g = acc_scale_g_per_count * (acc_counts - acc_bias_counts) (per axis).

    Attributes:
        acc_bias_counts: (3,) accelerometer zero-g level, counts (body axis order, Ax/Ay sign-flipped layout).
        gyro_bias_counts: (3,) gyro zero-rate level, counts.
        acc_scale_g_per_count: (3,) per-axis accelerometer scale, g/count.
        gyro_matrix_rad_s_per_count: (3, 3) counts -> body rad/s (diagonal for the datasheet).
        static: the static interval the biases came from.
        method: "datasheet" or "learned".
        meta: free-form provenance (JSON-serialisable), e.g. the learned calibration's fit residual.
    """

    acc_bias_counts: Array
    gyro_bias_counts: Array
    acc_scale_g_per_count: Array
    gyro_matrix_rad_s_per_count: Array
    static: StaticInterval
    method: str = "datasheet"
    meta: dict = field(default_factory=dict)


def check_imu_samples(imu: ImuSamples) -> tuple[Array, Array, Array]:
    """Validate an ImuSamples' shapes; return (t_s (N,), omega_body_rad_s (N, 3), acc_body_g (N, 3)) as floats."""
    t = np.asarray(imu.t_s, dtype=float)
    omega = np.asarray(imu.omega_body_rad_s, dtype=float)
    acc = np.asarray(imu.acc_body_g, dtype=float)
    if t.ndim != 1 or omega.shape != (len(t), 3) or acc.shape != (len(t), 3):
        raise OrientrackError(
            f"expected t_s (N,), omega_body_rad_s (N, 3) and acc_body_g (N, 3), got {t.shape}, {omega.shape}, "
            f"{acc.shape}"
        )
    return t, omega, acc


def check_raw_imu(raw: RawImu) -> tuple[Array, Array, Array]:
    """Validate a RawImu's shapes; return (t_s (N,), acc_counts (N, 3), gyro_counts (N, 3)) as float arrays."""
    if not isinstance(raw, RawImu):
        raise OrientrackError(f"expected a RawImu, got {type(raw).__name__}")
    t = np.asarray(raw.t_s, dtype=float)
    acc = np.asarray(raw.acc_counts, dtype=float)
    gyro = np.asarray(raw.gyro_counts, dtype=float)
    n = t.shape[0] if t.ndim == 1 else -1
    if t.ndim != 1 or acc.shape != (n, 3) or gyro.shape != (n, 3):
        raise OrientrackError(
            f"expected RawImu with t_s (N,), acc_counts (N, 3), gyro_counts (N, 3), got t_s {t.shape}, "
            f"acc_counts {acc.shape}, gyro_counts {gyro.shape}" + (f" ({raw.source})" if raw.source else "")
        )
    if n < 2:
        raise OrientrackError(
            f"expected at least 2 IMU samples, got {n}" + (f" ({raw.source})" if raw.source else "")
        )
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(acc)) and np.all(np.isfinite(gyro))):
        raise OrientrackError(
            "expected finite IMU counts and times, got NaN or Inf"
            + (f" ({raw.source})" if raw.source else "")
        )
    return t, acc, gyro


def moving_average(x: Array, n: int) -> Array:
    """Centred moving average of ``n`` samples along axis 0, windows shrinking at the edges. x: (N, k)."""
    if n <= 1:
        return x
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    half = n // 2
    idx = np.arange(x.shape[0])
    lo = np.clip(idx - half, 0, x.shape[0])
    hi = np.clip(idx - half + n, 0, x.shape[0])
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def detect_static_interval(
    raw: RawImu,
    max_duration_s: float = 5.0,
    *,
    gyro_tolerance_counts: float = 2.0,
    acc_tolerance_counts: float = 3.0,
    smoothing_s: float = 0.1,
    reference_s: float = 0.25,
    margin_s: float = 0.1,
    min_duration_s: float = 0.25,
    min_rest_s: float = 1.0,
) -> StaticInterval:
    """The interval at rest at the start of a recording: low gyro and accelerometer variation.

    The reference level is the median of the first ``reference_s``; the body counts as moving from the
    first sample where the moving average (over ``smoothing_s``) of either sensor leaves the reference by
    more than its tolerance on any axis. The interval ends ``margin_s`` before that, and at most
    ``max_duration_s`` after the start. If that leaves less than ``min_duration_s`` (the recording starts in
    motion), a minimal window of ``min_duration_s`` is used and a warning is issued: never an error. The gyro
    bias then comes from the longest rest of at least ``min_rest_s`` in the recording (:func:`find_rest`), if
    there is one: a mean over moving samples is off by their mean rate (the ECE276A train sets cut at their first
    motion, ``benchmarks/start_in_motion.py``: GN's heading-aligned / segment-aligned error on set 5 4.53 / 3.41
    deg with the first samples' bias, 2.09 / 1.15 deg with its final rest's; medians 1.02 / 0.95 and 1.16 / 0.96
    deg, the solvers' own rests re-measure the bias on most sets; 1.06 / 0.84 deg for the whole sets).

    Static noise on the ECE276A rig is about 0.6 counts (gyro) and 0.4 counts (accelerometer) rms, and one
    gyro count is about 0.97 deg/s, so the default tolerances flag motion above roughly 2 deg/s or 0.03 g.

    Args:
        raw: the raw recording.
        max_duration_s: cap on the interval length, s.
        gyro_tolerance_counts, acc_tolerance_counts: allowed deviation of the smoothed signal, counts.
        smoothing_s: moving-average window, s.
        reference_s: length of the initial window whose median is the rest level, s.
        margin_s: samples this close to the first motion are left out, s.
        min_duration_s: shortest acceptable interval, s (also the fallback window).
        min_rest_s: shortest later rest the gyro bias may come from, s.
    Returns:
        The static interval (samples [0, n_samples)).
    """
    t, acc, gyro = check_raw_imu(raw)
    if max_duration_s <= 0:
        raise OrientrackError(f"expected max_duration_s > 0, got {max_duration_s}")
    n = t.shape[0]
    period = float(np.median(np.diff(t)))
    if not period > 0:
        raise OrientrackError(f"expected increasing IMU time stamps, got median step {period}")
    rel = t - t[0]

    def count(duration: float) -> int:
        return int(np.clip(np.searchsorted(rel, duration - 0.5 * period, side="right"), 1, n))

    n_ref = max(count(reference_s), 3) if n >= 3 else n
    n_smooth = max(int(round(smoothing_s / period)), 1)
    dev_g = np.abs(moving_average(gyro, n_smooth) - np.median(gyro[:n_ref], axis=0))
    dev_a = np.abs(moving_average(acc, n_smooth) - np.median(acc[:n_ref], axis=0))
    moving = np.any(dev_g > gyro_tolerance_counts, axis=1) | np.any(dev_a > acc_tolerance_counts, axis=1)
    first_motion = int(np.argmax(moving)) if np.any(moving) else n
    n_margin = int(round(margin_s / period))
    n_cap = count(max_duration_s)
    n_static = min(first_motion - n_margin if first_motion < n else n, n_cap)
    capped = n_static >= n_cap and first_motion - n_margin >= n_cap
    n_min = min(count(min_duration_s), n)
    minimal = n_static < n_min
    rest = None
    if minimal:
        rest = find_rest(
            raw,
            min_duration_s=min_rest_s,
            gyro_tolerance_counts=gyro_tolerance_counts,
            acc_tolerance_counts=acc_tolerance_counts,
            smoothing_s=smoothing_s,
            block_s=reference_s,
            margin_s=margin_s,
        )
        if rest is None and first_motion >= count(MIN_START_REST_S):
            # Up to the first motion: the smoothing finds a sudden start up to half its window early, and the
            # samples before a slow one move by less than the tolerance.
            rest = (0, first_motion)
        if rest is not None:
            where = (
                f"the gyro bias from the rest at {rel[rest[0]]:.2f}-{rel[rest[1] - 1] + period:.2f} s, the "
                f"accelerometer bias from the first {n_min} samples"
            )
        else:
            where = (
                f"the first {n_min} samples for the biases (no rest of {min_rest_s:g} s found later either): the "
                "gyro bias is left to the solvers, as if unknown"
            )
        warnings.warn(
            f"no static interval found at the start of {raw.source or 'the recording'} (motion after "
            f"{rel[min(first_motion, n - 1)]:.2f} s); using {where}",
            RuntimeWarning,
            stacklevel=2,
        )
        n_static = n_min
    return StaticInterval(
        n_samples=int(n_static),
        duration_s=float(rel[n_static - 1] + period),
        capped=bool(capped),
        minimal=bool(minimal),
        gyro_rest=rest,
        gyro_bias_at_rest=not minimal or rest is not None,
    )


def find_rest(
    raw: RawImu,
    min_duration_s: float = 1.0,
    *,
    gyro_tolerance_counts: float = 2.0,
    acc_tolerance_counts: float = 3.0,
    smoothing_s: float = 0.1,
    block_s: float = 0.25,
    margin_s: float = 0.1,
) -> tuple[int, int] | None:
    """The longest stretch anywhere in a recording where the body rests, or None if none lasts ``min_duration_s``.

    The recording is cut into blocks of ``block_s``; a block rests if the moving average (over ``smoothing_s``)
    of both sensors stays within their tolerances of the block's median on every axis (the test of
    :func:`detect_static_interval`, about 2 deg/s and 0.03 g on the ECE276A rig). Consecutive resting blocks
    form one rest while their medians stay within the tolerances of the first one's, so a slow turn does not
    chain into a rest; ``margin_s`` is trimmed at both ends. A gyro lock-up (:func:`orientrack.dropouts.
    detect_gyro_dropouts`: a flat gyro while the accelerometer moves) fails the accelerometer test.

    Args:
        raw: the raw recording.
        min_duration_s: shortest rest returned, s (after the trim).
        gyro_tolerance_counts, acc_tolerance_counts: allowed deviation of the smoothed signal, counts.
        smoothing_s: moving-average window, s.
        block_s: block length, s.
        margin_s: trimmed at each end of a rest, s.
    Returns:
        (start, end): the rest's samples [start, end), or None.
    """
    t, acc, gyro = check_raw_imu(raw)
    period = float(np.median(np.diff(t)))
    n_block = max(int(round(block_s / period)), 2)
    m = t.shape[0] // n_block
    if m == 0:
        return None
    n_smooth = max(int(round(smoothing_s / period)), 1)
    x = np.hstack([moving_average(gyro, n_smooth), moving_average(acc, n_smooth)])[: m * n_block]
    blocks = x.reshape(m, n_block, 6)
    level = np.median(blocks, axis=1)  # (m, 6)
    tol = np.repeat([gyro_tolerance_counts, acc_tolerance_counts], 3)
    still = np.all(np.abs(blocks - level[:, None, :]) <= tol, axis=(1, 2))
    best, i = (0, 0), 0
    while i < m:
        if not still[i]:
            i += 1
            continue
        j = i + 1
        while j < m and still[j] and np.all(np.abs(level[j] - level[i]) <= tol):
            j += 1
        if j - i > best[1] - best[0]:
            best = (i, j)
        i = j
    n_margin = int(round(margin_s / period))
    start, end = best[0] * n_block + n_margin, best[1] * n_block - n_margin
    if end <= start or (end - start) * period < min_duration_s:
        return None
    return int(start), int(end)


def static_biases(raw: RawImu, static: StaticInterval, acc_scale_g_per_count: Array) -> tuple[Array, Array]:
    """Biases from a static interval: gyro = mean (over its ``gyro_rest`` if set); accelerometer = mean - (+1 g
    along body z) in counts.

    Args:
        raw: the raw recording.
        static: the interval at rest.
        acc_scale_g_per_count: (3,) accelerometer scale, g/count.
    Returns:
        (acc_bias_counts (3,), gyro_bias_counts (3,)).
    """
    _, acc, gyro = check_raw_imu(raw)
    k = static.n_samples
    scale = np.broadcast_to(np.asarray(acc_scale_g_per_count, dtype=float), (3,))
    acc_bias = acc[:k].mean(axis=0) - _GRAVITY_BODY_AT_REST_G / scale
    i0, i1 = static.gyro_rest if static.gyro_rest is not None else (0, k)
    gyro_bias = gyro[i0:i1].mean(axis=0)
    return acc_bias, gyro_bias


def calibrate_datasheet(
    raw: RawImu,
    params: DatasheetParams = DatasheetParams(),
    max_static_s: float = 5.0,  # noqa: B008
) -> Calibration:
    """Datasheet calibration with biases from the initial static interval.

    Args:
        raw: the raw recording.
        params: sensor constants.
        max_static_s: cap on the static interval, s.
    Returns:
        A Calibration with diagonal gyro matrix Vref/adc_max/S_gyro (rad/s per count) and accelerometer scale
        Vref/adc_max/S_acc (g per count) on every axis.
    """
    static = detect_static_interval(raw, max_duration_s=max_static_s)
    acc_scale = np.full(3, params.acc_scale_g_per_count)
    acc_bias, gyro_bias = static_biases(raw, static, acc_scale)
    tilt = rest_tilt_deg(raw, static, params)
    if not static.minimal and tilt > LEVEL_REST_DEG:
        warnings.warn(
            f"{raw.source or 'the recording'}: at rest the accelerometer points {tilt:.0f} deg away from body z "
            "(taken from its datasheet 0 g level); the datasheet biases take the rest as level, so a tilted start "
            "shows as a constant tilt error: a learned calibration (orientrack calibrate) fits the 0 g level instead",
            RuntimeWarning,
            stacklevel=2,
        )
    return Calibration(
        acc_bias_counts=acc_bias,
        gyro_bias_counts=gyro_bias,
        acc_scale_g_per_count=acc_scale,
        gyro_matrix_rad_s_per_count=np.eye(3) * params.gyro_scale_rad_s_per_count,
        static=static,
        method="datasheet",
        meta={
            "vref_v": params.vref_v,
            "adc_max": params.adc_max,
            "acc_sensitivity_v_per_g": params.acc_sensitivity_v_per_g,
            "gyro_sensitivity_v_per_dps": params.gyro_sensitivity_v_per_dps,
        },
    )


LEVEL_REST_DEG = 15.0
"""A rest whose gravity direction, from the datasheet 0 g level, is further than this from body z is not level
(the ECE276A rig rests within 7 deg by that measure: its y axis's 0 g level is 10 counts, 0.1 g, off the nominal
one)."""


def rest_tilt_deg(raw: RawImu, static: StaticInterval, params: DatasheetParams = DatasheetParams()) -> float:  # noqa: B008
    """The angle between body z and gravity at the static interval, from the accelerometer's datasheet 0 g level.

    Args:
        raw: the raw recording.
        static: its static interval.
        params: sensor constants (the 0 g level).
    Returns:
        Degrees (0: level).
    """
    _, acc, _ = check_raw_imu(raw)
    g = acc[: static.n_samples].mean(axis=0) - params.acc_zero_g_counts
    norm = float(np.linalg.norm(g))
    return float(np.degrees(np.arccos(np.clip(g[2] / norm, -1.0, 1.0)))) if norm > 0 else 180.0


def apply_calibration(raw: RawImu, cal: Calibration) -> ImuSamples:
    """Convert raw counts to physical units.

    Args:
        raw: the raw recording.
        cal: the calibration.
    Returns:
        ImuSamples with omega_body_rad_s = G (w - b_w) and acc_body_g = s ⊙ (a - b_a), (N, 3) each.
    """
    t, acc, gyro = check_raw_imu(raw)
    G = np.asarray(cal.gyro_matrix_rad_s_per_count, dtype=float)
    if G.shape != (3, 3):
        raise OrientrackError(f"expected gyro_matrix_rad_s_per_count of shape (3, 3), got {G.shape}")
    omega = (gyro - np.asarray(cal.gyro_bias_counts, dtype=float)) @ G.T
    acc_g = (acc - np.asarray(cal.acc_bias_counts, dtype=float)) * np.asarray(
        cal.acc_scale_g_per_count, dtype=float
    )
    return ImuSamples(t_s=t.copy(), omega_body_rad_s=omega, acc_body_g=acc_g, source=raw.source)


def calibration_summary(cal: Calibration, raw: RawImu) -> dict:
    """A JSON-serialisable summary like Table I of the original report.

    Args:
        cal: the calibration.
        raw: the recording it was made for (for the static-interval statistics).
    Returns:
        dict with the static window (s, samples, capped, minimal), biases in counts and volts, scales
        (acc g/count and V/g; gyro matrix rad/s per count and its diagonal as V/(deg/s)), and the calibrated
        static mean |omega| (rad/s) and |acc| (g).
    """
    samples = apply_calibration(raw, cal)
    k = cal.static.n_samples
    meta = cal.meta or {}
    vref = float(meta.get("vref_v", DatasheetParams.vref_v))
    adc_max = float(meta.get("adc_max", DatasheetParams.adc_max))
    volt_per_count = vref / adc_max
    acc_scale = np.asarray(cal.acc_scale_g_per_count, dtype=float)
    G = np.asarray(cal.gyro_matrix_rad_s_per_count, dtype=float)
    gyro_diag_dps = np.rad2deg(np.diag(G))
    return {
        "method": cal.method,
        "source": raw.source,
        "static_duration_s": float(cal.static.duration_s),
        "static_samples": int(k),
        "static_capped": bool(cal.static.capped),
        "static_minimal": bool(cal.static.minimal),
        "gyro_bias_at_rest": bool(cal.static.gyro_bias_at_rest),
        "gyro_bias_rest_s": None
        if cal.static.gyro_rest is None
        else [float(raw.t_s[i] - raw.t_s[0]) for i in (cal.static.gyro_rest[0], cal.static.gyro_rest[1] - 1)],
        "acc_bias_counts": [float(v) for v in cal.acc_bias_counts],
        "acc_bias_v": [float(v) * volt_per_count for v in cal.acc_bias_counts],
        "gyro_bias_counts": [float(v) for v in cal.gyro_bias_counts],
        "gyro_bias_v": [float(v) * volt_per_count for v in cal.gyro_bias_counts],
        "acc_scale_g_per_count": [float(v) for v in acc_scale],
        "acc_sensitivity_v_per_g": [float(volt_per_count / v) for v in acc_scale],
        "gyro_matrix_rad_s_per_count": [[float(v) for v in row] for row in G],
        "gyro_sensitivity_v_per_dps": [float(volt_per_count / v) for v in gyro_diag_dps],
        "static_mean_gyro_norm_rad_s": float(np.mean(np.linalg.norm(samples.omega_body_rad_s[:k], axis=1))),
        "static_mean_acc_norm_g": float(np.mean(np.linalg.norm(samples.acc_body_g[:k], axis=1))),
        "static_std_gyro_counts": [float(v) for v in np.std(np.asarray(raw.gyro_counts, float)[:k], axis=0)],
        "static_std_acc_counts": [float(v) for v in np.std(np.asarray(raw.acc_counts, float)[:k], axis=0)],
    }


def format_calibration_summary(summary: dict) -> str:
    """A printable table of :func:`calibration_summary`'s output (degrees only here, at the edge)."""

    def vec(v: list, fmt: str) -> str:
        return "[" + ", ".join(format(x, fmt) for x in v) + "]"

    rows = [
        ("method", str(summary.get("method", ""))),
        ("source", str(summary.get("source", ""))),
        (
            "static window",
            f"{summary['static_duration_s']:.2f} s, {summary['static_samples']} samples"
            + (" (capped)" if summary.get("static_capped") else "")
            + (
                (
                    " (MINIMAL: no rest at the start)"
                    if summary.get("gyro_bias_rest_s")
                    else " (MINIMAL: no rest found)"
                )
                if summary.get("static_minimal")
                else ""
            ),
        ),
        *(
            [("gyro bias from rest", "{:.2f}-{:.2f} s".format(*summary["gyro_bias_rest_s"]))]
            if summary.get("gyro_bias_rest_s")
            else []
        ),
        *(
            [("gyro bias", "from moving samples (no rest): left to the solvers")]
            if summary.get("gyro_bias_at_rest") is False
            else []
        ),
        ("acc bias (counts)", vec(summary["acc_bias_counts"], ".2f")),
        ("acc bias (V)", vec(summary["acc_bias_v"], ".4f")),
        ("gyro bias (counts)", vec(summary["gyro_bias_counts"], ".2f")),
        ("gyro bias (V)", vec(summary["gyro_bias_v"], ".4f")),
        ("acc scale (g/count)", vec(summary["acc_scale_g_per_count"], ".6f")),
        ("acc sensitivity (mV/g)", vec([1e3 * v for v in summary["acc_sensitivity_v_per_g"]], ".1f")),
        (
            "gyro scale diag (deg/s/count)",
            vec(
                [float(np.rad2deg(r[i])) for i, r in enumerate(summary["gyro_matrix_rad_s_per_count"])], ".4f"
            ),
        ),
        (
            "gyro sensitivity (mV/(deg/s))",
            vec([1e3 * v for v in summary["gyro_sensitivity_v_per_dps"]], ".3f"),
        ),
        ("static mean |gyro| (rad/s)", f"{summary['static_mean_gyro_norm_rad_s']:.4f}"),
        ("static mean |acc| (g)", f"{summary['static_mean_acc_norm_g']:.4f}"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(width)}  {v}" for k, v in rows)
