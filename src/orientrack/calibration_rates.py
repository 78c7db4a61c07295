"""Calibration of logs already in rad/s and g, learned from motion capture (any IMU, CSV input).

What :mod:`orientrack.calibration_fit` learns from ADC counts, for a log that comes in physical units: the gyro's
scale factors and axis misalignment, as one symmetric 3x3 correction C (true rate = C ω_measured), the
accelerometer's per-axis scale and bias, and, for scoring, each recording's clock offset to the motion capture
and the rotation between the IMU body and the tracked body, fitted jointly over recordings.

The gyro fit compares short windows (:func:`orientrack.truth_align.window_increments`): the reference's rotation
increment φ_ref (truth body frame) against the integrated measured rate X (IMU frame), φ_ref ≈ B X with
B = R_body_truth^T C (plus a constant rate per recording, its gyro bias, kept out of B). A Huber-weighted
least-squares fit of B over all recordings, then its polar decomposition
B = U P splits it into the rotation U = R_body_truth^T and the symmetric positive definite C = P: a rotation
part of the gyro's error cannot be told from the body rotation, and goes with it. Each recording's clock offset
is found first (:func:`orientrack.truth_align.align_truth_to_imu`, from the best rate correlation) and refitted
once with the corrected rates. The windows pair each gyro sample with the interval it describes (``gyro_timing``:
the one that starts at it, or the one that ends at it); the offsets hold for that pairing, and the calibration
keeps it for the solvers.

The accelerometer gets a scale and a bias per axis, from the samples turning slowly (corrected rate below
``still_rate_rad_s``): each axis's reading against gravity on that axis, from the reference, a line through the
median reading at each level, the axes' gains pooled and each shrunk toward the pool by its own precision (one
sensor's axes share most of their sensitivity). A scale needs the axis seen at levels spanning half a g or more;
an axis that never is (the z axis of a body kept roughly level, which reads about 1 g in every pose) takes the
pooled scale (1 if no axis is fitted) and only its bias is fitted. The bias also takes up a tilt of the
reference's world against gravity. A datasheet's accelerometer sensitivity can be 10 % off (the ECE276A rig's
ADXL335: 300 mV/g on paper, about 335 at 3.3 V); with biases that make the level reading right, its tilt
readings are then about 12 % too large. A reference whose world has x or y up (OptiTrack's default is y) is turned
to z up for this fit by the quarter turn :func:`orientrack.truth_world.world_up` finds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack import so3, truth_align, truth_world
from orientrack.calibration import check_imu_samples
from orientrack.data import GroundTruth, ImuSamples
from orientrack.errors import OrientrackError
from orientrack.evaluate import align_truth
from orientrack.io.json_file import load_json, load_json_as, save_json

Array = NDArray[np.float64]

KIND = "rates"
"""The ``kind`` a rate calibration's JSON carries (the count calibration of calibration_fit has none)."""

GYRO_TIMINGS = ("forward", "backward")
"""How a gyro sample may pair with its interval (as ``orientrack.trajectory.SolverOptions.gyro_timing``)."""


@dataclass(frozen=True)
class RateCalibration:
    """A calibration of logs in rad/s and g, learned from motion capture (see the module docstring).

    Attributes:
        gyro_correction: (3, 3) symmetric C, true rate = C ω_measured (IMU body frame, rad/s).
        acc_scale: (3,) per-axis factor on the measured specific force (an axis not seen at enough levels takes
            the fitted axes' mean; ``meta["acc_scale_fitted"]`` says which were fitted).
        acc_bias_g: (3,) added after the scale, g.
        R_body_truth: (3, 3) truth-body -> IMU-body rotation.
        clock_offset_s: median over the recordings of the truth-minus-IMU clock offset, s.
        clock_offsets_s: (K,) each recording's, s.
        gyro_residual_rms_rad_s: RMS over the windows of |φ_ref - B X| / window length after the fit, rad/s.
        acc_residual_rms_g: RMS of the accelerometer fit over the samples at rest, g.
        windows: windows in the gyro fit; still_samples: samples in the accelerometer fit.
        sources: the IMU files.
        window_s: the windows' length, s.
        gyro_timing: the pairing of each gyro sample with its interval the fit used ("forward" or "backward", as
            :class:`orientrack.trajectory.SolverOptions`); the clock offsets hold for it, and the solvers should
            integrate with it.
    """

    gyro_correction: Array
    acc_scale: Array
    acc_bias_g: Array
    R_body_truth: Array
    clock_offset_s: float
    clock_offsets_s: Array
    gyro_residual_rms_rad_s: float
    acc_residual_rms_g: float
    windows: int
    still_samples: int
    sources: tuple[str, ...] = ()
    window_s: float = 0.1
    gyro_timing: str = "forward"
    meta: dict = field(default_factory=dict)

    def apply(self, imu: ImuSamples) -> ImuSamples:
        """The samples corrected: ω' = C ω, a' = s ⊙ a + b."""
        t, omega, acc = check_imu_samples(imu)
        return ImuSamples(
            t, omega @ self.gyro_correction.T, acc * self.acc_scale + self.acc_bias_g, imu.source
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, with the gyro correction's scale factors (eigenvalues) and the body rotation's angle."""
        return {
            "kind": KIND,
            "gyro_correction": self.gyro_correction.tolist(),
            "gyro_scale_factors": np.linalg.eigvalsh(self.gyro_correction).tolist(),
            "acc_scale": self.acc_scale.tolist(),
            "acc_bias_g": self.acc_bias_g.tolist(),
            "R_body_truth": self.R_body_truth.tolist(),
            "body_rotation_deg": float(np.degrees(so3.angle(self.R_body_truth))),
            "clock_offset_s": self.clock_offset_s,
            "clock_offsets_s": self.clock_offsets_s.tolist(),
            "gyro_residual_rms_rad_s": self.gyro_residual_rms_rad_s,
            "acc_residual_rms_g": self.acc_residual_rms_g,
            "windows": self.windows,
            "still_samples": self.still_samples,
            "sources": list(self.sources),
            "window_s": self.window_s,
            "gyro_timing": self.gyro_timing,
            "meta": self.meta,
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> RateCalibration:
        """The inverse of :meth:`to_dict` (OrientrackError for anything else)."""
        if not isinstance(d, dict) or d.get("kind") != KIND:
            raise OrientrackError(f"expected a rate calibration (kind {KIND!r}), got {type(d).__name__}")
        try:
            C = np.asarray(d["gyro_correction"], dtype=float)
            R = np.asarray(d["R_body_truth"], dtype=float)
            s = np.asarray(d["acc_scale"], dtype=float)
            b = np.asarray(d["acc_bias_g"], dtype=float)
            offsets = np.asarray(d["clock_offsets_s"], dtype=float).reshape(-1)
            cal = RateCalibration(
                gyro_correction=C,
                acc_scale=s,
                acc_bias_g=b,
                R_body_truth=R,
                clock_offset_s=float(d["clock_offset_s"]),
                clock_offsets_s=offsets,
                gyro_residual_rms_rad_s=float(d["gyro_residual_rms_rad_s"]),
                acc_residual_rms_g=float(d["acc_residual_rms_g"]),
                windows=int(d["windows"]),
                still_samples=int(d["still_samples"]),
                sources=tuple(str(x) for x in d.get("sources", [])),
                window_s=float(d.get("window_s", 0.1)),
                gyro_timing=str(d.get("gyro_timing", "forward")),
                meta=dict(d.get("meta", {})),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise OrientrackError(f"expected a complete rate calibration, got a bad field: {exc!r}") from None
        if cal.gyro_timing not in GYRO_TIMINGS:
            raise OrientrackError(f"expected gyro_timing in {GYRO_TIMINGS}, got {cal.gyro_timing!r}")
        finite = all(np.all(np.isfinite(a)) for a in (C, R, s, b))
        if C.shape != (3, 3) or R.shape != (3, 3) or s.shape != (3,) or b.shape != (3,) or not finite:
            raise OrientrackError(
                "expected finite gyro_correction (3, 3), R_body_truth (3, 3), acc_scale and bias (3,)"
            )
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise OrientrackError("expected R_body_truth to be a rotation matrix")
        return cal


def is_rate_calibration(path: str | Path) -> bool:
    """Whether a JSON file holds a rate calibration (never raises: anything unreadable is not one)."""
    try:
        return load_json(path, "rate calibration").get("kind") == KIND
    except Exception:  # a missing or damaged file is simply not one; the loader says why
        return False


def save_rate_calibration(path: str | Path, cal: RateCalibration) -> None:
    """Write a rate calibration as JSON, through a temporary file and a rename (never half-written)."""
    save_json(path, cal.to_dict())


def load_rate_calibration(path: str | Path) -> RateCalibration:
    """Read a rate calibration written by :func:`save_rate_calibration`; OrientrackError names the file."""
    return load_json_as(path, "rate calibration", RateCalibration.from_dict)


def _polar(B: Array) -> tuple[Array, Array]:
    """B = U P with U the rotation nearest B and P = U^T B symmetric (positive definite for a B near a rotation)."""
    U = so3.project_to_so3(B)
    P = U.T @ B
    return U, 0.5 * (P + P.T)


def _fit_B(X: Array, Y: Array, lengths: Array, group: NDArray[np.int64]) -> tuple[Array, Array, Array]:
    """Huber-weighted least squares of Y ≈ X B^T + L c_k^T, with a constant-rate term c_k per recording k (a gyro
    bias, kept out of B). Returns (B, residual norms, final weights: 0 for a rejected window)."""
    D = np.zeros((X.shape[0], 3 + int(group.max()) + 1))
    D[:, :3] = X
    D[np.arange(X.shape[0]), 3 + group] = lengths
    theta, r, w = truth_align.robust_lstsq(D, Y)
    return np.asarray(theta[:3].T, dtype=float), r, w


def fit_rate_calibration(
    recordings: list[tuple[ImuSamples, GroundTruth]],
    dropout_masks: Sequence[ArrayLike | None] | None = None,
    *,
    window_s: float = 0.1,
    stride_s: float = 0.02,
    still_rate_rad_s: float = 0.3,
    gyro_timing: str = "forward",
) -> RateCalibration:
    """Learn the gyro correction, the accelerometer biases, the body rotation and the clock offsets
    jointly from calibrated IMU logs with motion capture (see the module docstring).

    Args:
        recordings: [(samples, reference on its own clock and body frame)].
        dropout_masks: per recording, (N,) bool gyro dropouts, or None.
        window_s, stride_s: the compared windows (:func:`orientrack.truth_align.window_increments`).
        gyro_timing: "forward" (a gyro sample describes the interval that starts at it) or "backward" (that ends
            at it, as BROAD's sensor); the fitted clock offsets are for that pairing.
        still_rate_rad_s: samples turning slower than this (corrected rate) feed the accelerometer fit, rad/s (at
            0.3 rad/s a 10 cm lever arm adds 0.001 g of centripetal acceleration; the medians the fit takes stand
            up to the linear accelerations of the hand that turns the body).
    Returns:
        RateCalibration.
    Raises:
        OrientrackError: no recording, a bad pairing, too few windows or still samples.
    """
    if not recordings:
        raise OrientrackError("expected at least one (ImuSamples, GroundTruth) recording, got none")
    masks: list[Any] = list(dropout_masks) if dropout_masks is not None else [None] * len(recordings)
    if len(masks) != len(recordings):
        raise OrientrackError(
            f"expected one dropout mask per recording ({len(recordings)}), got {len(masks)}"
        )
    for imu, truth in recordings:
        if not isinstance(imu, ImuSamples) or not isinstance(truth, GroundTruth):
            raise OrientrackError(
                f"expected (ImuSamples, GroundTruth) pairs, got ({type(imu).__name__}, {type(truth).__name__})"
            )
    if gyro_timing not in GYRO_TIMINGS:
        raise OrientrackError(f"expected gyro_timing in {GYRO_TIMINGS}, got {gyro_timing!r}")
    kw: dict[str, Any] = dict(window_s=window_s, stride_s=stride_s, gyro_timing=gyro_timing)
    offsets = []
    for (imu, truth), mask in zip(recordings, masks, strict=True):
        al = truth_align.align_truth_from_any_clock(imu, truth, dropout_mask=mask, **kw)
        offsets.append(al.clock_offset_s)
    C = np.eye(3)
    for refit in (True, False):
        pairs = [
            truth_align.window_increments(imu, truth, o, dropout_mask=mask, **kw)
            for (imu, truth), mask, o in zip(recordings, masks, offsets, strict=True)
        ]
        X = np.concatenate([p[0] for p in pairs])
        Y = np.concatenate([p[1] for p in pairs])
        lengths = np.concatenate([p[2] for p in pairs])
        group = np.concatenate([np.full(len(p[0]), k) for k, p in enumerate(pairs)])
        if X.shape[0] < 30:
            raise OrientrackError(f"expected at least 30 usable windows to fit the gyro, got {X.shape[0]}")
        B, r, w = _fit_B(X, Y, lengths, group)
        U, C = _polar(B)
        if refit:  # the offsets once more, with the corrected rates
            offsets = [
                truth_align.align_truth_to_imu(
                    _corrected(imu, C), truth, dropout_mask=mask, center_s=o, search_s=0.02, **kw
                ).clock_offset_s
                for (imu, truth), mask, o in zip(recordings, masks, offsets, strict=True)
            ]
    R_body_truth = U.T
    good = w > 0  # the windows the fit kept
    gyro_rms = float(np.sqrt(np.mean((r[good] / lengths[good]) ** 2)))
    s, b, fitted, ups, acc_rms, n_still = _fit_acc(
        recordings, masks, offsets, C, R_body_truth, still_rate_rad_s
    )
    return RateCalibration(
        gyro_correction=C,
        acc_scale=s,
        acc_bias_g=b,
        R_body_truth=R_body_truth,
        clock_offset_s=float(np.median(offsets)),
        clock_offsets_s=np.asarray(offsets, dtype=float),
        gyro_residual_rms_rad_s=gyro_rms,
        acc_residual_rms_g=acc_rms,
        windows=int(good.sum()),
        still_samples=n_still,
        sources=tuple(imu.source for imu, _ in recordings),
        window_s=float(window_s),
        gyro_timing=gyro_timing,
        meta={
            "stride_s": stride_s,
            "still_rate_rad_s": still_rate_rad_s,
            "acc_scale_fitted": [bool(x) for x in fitted],
            "reference_up_axes": [None if up is None else up.axis for up in ups],
            "reference_levelled": [up is not None and up.levels for up in ups],
        },
    )


def _corrected(imu: ImuSamples, C: Array) -> ImuSamples:
    return ImuSamples(imu.t_s, np.asarray(imu.omega_body_rad_s) @ C.T, imu.acc_body_g, imu.source)


def _fit_acc(
    recordings: list[tuple[ImuSamples, GroundTruth]],
    masks: list[ArrayLike | None],
    offsets: list[float],
    C: Array,
    R_body_truth: Array,
    still_rate_rad_s: float,
    min_span_g: float = 0.5,
    axis_spread: float = 0.01,
) -> tuple[Array, Array, NDArray[np.bool_], list[truth_world.WorldUp | None], float, int]:
    """Per axis j, the scale s_j and bias b_j with s_j a_j + b_j ≈ (R_world_body^T ẑ)_j over slowly turning samples.

    The reading is the noisy side (linear accelerations, noise) and the reference's gravity component g_j the
    exact one, so the reading is regressed on it, a_j ≈ k_j g_j + c_j (:func:`_reading_gain`; the other way
    round the slope shrinks toward 0 with the reading's noise, and on a body kept roughly level that sent a
    scale to 0.05). The axes' gains k_j are pooled into their precision-weighted mean, and each is shrunk toward
    it as far as its standard error allows against a spread of ``axis_spread`` between the axes of one sensor.
    An axis whose levels span less than ``min_span_g`` (the z axis of a body that never tilts far) takes the
    pooled gain; with none fitted the scale stays 1. s_j = 1 / k_j, and b_j is the median of g_j - s_j a_j.

    A reference whose world has x or y up (OptiTrack's default is y) is turned to z up first, by the quarter turn
    :func:`orientrack.truth_world.world_up_from_samples` finds on the same samples.

    Returns:
        s (3,), b (3,) g, fitted (3,) bool, each recording's WorldUp (None: too few samples), RMS of
        |s a + b - g| over the samples (g), the sample count.
    """
    acc_rows, up_rows, ups = [], [], []
    for (imu, truth), mask, o in zip(recordings, masks, offsets, strict=True):
        t, omega, acc = check_imu_samples(imu)
        R_truth, valid = align_truth(t, truth, o, interpolate=True)
        still = truth_world.slow_samples(omega @ C.T, valid, mask, still_rate_rad_s)
        R_world_body = R_truth[still] @ R_body_truth.T
        up = truth_world.world_up_from_samples(R_world_body, acc[still])
        if up is not None and up.levels:
            R_world_body = up.R_zup_world @ R_world_body
        ups.append(up)
        acc_rows.append(acc[still])
        up_rows.append(R_world_body[:, 2, :])  # world z in body coordinates: the third row
    A = np.concatenate(acc_rows)
    G = np.concatenate(up_rows)
    if A.shape[0] < 30:
        raise OrientrackError(
            f"expected at least 30 slowly turning samples to fit the accelerometer, got {A.shape[0]}"
        )
    fits = [_reading_gain(G[:, j], A[:, j], min_span_g) for j in range(3)]
    fitted = np.array([f is not None for f in fits])
    gain = np.ones(3)
    if fitted.any():
        g = np.array([f[0] for f in fits if f is not None])
        prec = np.array([f[1] for f in fits if f is not None]) ** -2.0
        common = float(np.sum(prec * g) / np.sum(prec))
        # Each axis's gain shrunk toward the common one as far as its own standard error allows.
        gain[:] = common
        gain[fitted] = (prec * g + common / axis_spread**2) / (prec + 1.0 / axis_spread**2)
    s = 1.0 / gain
    b = np.median(G - s * A, axis=0)
    rms = float(np.sqrt(np.mean(np.sum((A * s + b - G) ** 2, axis=1))))
    return s, b, fitted, ups, rms, int(A.shape[0])


def _reading_gain(
    g: Array, a: Array, min_span_g: float, bin_g: float = 0.05, min_count: int = 5
) -> tuple[float, float] | None:
    """The gain of the line a ≈ gain g + offset through the median reading in each bin of g, and its standard error.

    Args:
        g: (K,) the reference's gravity component on one axis; a: (K,) the readings, g.
        min_span_g: the bins used must span at least this, g.
        bin_g: bin width, g; bins holding fewer than ``min_count`` samples are left out.
    Returns:
        (gain, standard error) of the count-weighted least-squares line through (mean g, median a) of the bins
        (the error from the bins' scatter about it), or None when fewer than 3 bins are left, they span less than
        ``min_span_g``, or the gain is not positive.
    """
    _, inverse, counts = np.unique(
        np.floor(g / bin_g).astype(np.int64), return_inverse=True, return_counts=True
    )
    keep = np.flatnonzero(counts >= min_count)
    if keep.size < 3:
        return None
    gm = np.array([np.mean(g[inverse == i]) for i in keep])
    if gm.max() - gm.min() < min_span_g:
        return None
    am = np.array([np.median(a[inverse == i]) for i in keep])
    sw = np.sqrt(counts[keep].astype(float))
    D = np.stack([gm, np.ones_like(gm)], axis=1) * sw[:, None]
    (gain, offset), *_ = np.linalg.lstsq(D, am * sw, rcond=None)
    if not gain > 0.1:  # a reading that falls as gravity on its axis grows: not this axis
        return None
    r = am * sw - D @ np.array([gain, offset])
    se = float(np.sqrt(np.sum(r**2) / max(1, len(gm) - 2) * np.linalg.inv(D.T @ D)[0, 0]))
    return float(gain), max(se, 1e-6)


def _pooled_note(cal: RateCalibration) -> str:
    """Which accelerometer axes took the pooled scale (not seen at levels half a g apart), for the summary."""
    fitted = cal.meta.get("acc_scale_fitted")
    if not isinstance(fitted, list) or len(fitted) != 3 or all(fitted):
        return ""
    pooled = [axis for axis, f in zip("xyz", fitted, strict=True) if not f]
    if len(pooled) == 3:
        return " (scale not fitted: no axis seen at levels half a g apart)"
    return f" ({', '.join(pooled)}: the pooled scale, not seen at levels half a g apart)"


def format_rate_calibration(cal: RateCalibration) -> str:
    """A short human-readable summary (what ``orientrack calibrate`` prints for CSV logs)."""
    scales = np.linalg.eigvalsh(cal.gyro_correction)
    lines = [
        f"rate calibration from {len(cal.sources)} recording(s): {cal.windows} windows, "
        f"{cal.still_samples} still samples",
        f"gyro correction C          {np.array2string(cal.gyro_correction, precision=4, suppress_small=True)}",
        f"gyro scale factors (eig C) {np.array2string(scales, precision=4)}",
        f"acc scale / bias (g)       {np.array2string(cal.acc_scale, precision=4)} / "
        f"{np.array2string(cal.acc_bias_g, precision=4)}{_pooled_note(cal)}",
        f"body rotation              {np.degrees(so3.angle(cal.R_body_truth)):.3f} deg",
        f"clock offsets (ms)         {np.array2string(1e3 * cal.clock_offsets_s, precision=1)} "
        f"(gyro timing {cal.gyro_timing})",
        f"gyro residual              {cal.gyro_residual_rms_rad_s:.4f} rad/s RMS",
        f"acc residual               {cal.acc_residual_rms_g:.4f} g RMS",
    ]
    return "\n".join(lines)
