"""``track --uncertainty``: the GN solution's tilt and heading standard deviations at every sample, and, with ground
truth, how the actual tilt error compares with them."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack import evaluate, quat
from orientrack.pipeline.config import TrackOutputs
from orientrack.trajectory import SolveResult

Array = NDArray[np.float64]

WITHIN_2_SIGMA_EXPECTED = 1.0 - math.exp(-4.0)
"""The fraction of samples whose tilt error is within 2 σ_tilt when the errors follow the model: σ_tilt² is the
variance of the 2-D horizontal error, so |e|² / (σ_tilt² / 2) is χ² with 2 degrees of freedom (98.2 %)."""


def orientation_sigmas(
    result: SolveResult, invalid_intervals: Sequence[tuple[int, int]] = ()
) -> tuple[Array, Array]:
    """Per-sample tilt and heading σ of a GN solution solved with ``covariance=True``.

    The heading σ is NaN from the first gyro dropout (or IMU time gap) on: the heading change inside one is
    unobservable from a 6-axis IMU, so the σ there would be the smoothness prior's, not knowledge.

    Args:
        result: the solve's result, with ``orientation_cov``.
        invalid_intervals: [start, end) sample ranges without gyro information.
    Returns:
        (sigma_tilt_rad, sigma_heading_rad), each (N,).
    Raises:
        ValueError: the result carries no covariance.
    """
    if result.orientation_cov is None:
        raise ValueError("expected a GN result solved with covariance=True, got one without orientation_cov")
    tilt, heading = evaluate.tilt_heading_sigma(quat.to_matrix(result.q_world_body), result.orientation_cov)
    if invalid_intervals:
        heading[min(a for a, _ in invalid_intervals) :] = np.nan
    return tilt, heading


def uncertainty_metrics(
    outputs: TrackOutputs, sigma_tilt: Array, sigma_heading: Array, q_world_body: Array
) -> dict[str, Any]:
    """metrics.json's ``uncertainty``: σ summaries and, with ground truth, the tilt error against the σ.

    Args:
        outputs: the run (its truth on the samples, if scored).
        sigma_tilt, sigma_heading: (N,) rad, from :func:`orientation_sigmas`.
        q_world_body: (N, 4) the trajectory the σs belong to.
    Returns:
        ``tilt_sigma_rms_deg``, ``tilt_sigma_max_deg``, ``heading_sigma_deg`` (at the last sample before the first
        dropout, or the end), ``heading_observable_until_s`` (the first dropout's start, or null), and with truth
        ``tilt_error_over_sigma`` (RMS tilt error / RMS σ_tilt over the scored samples; 1 when the errors follow
        the model, larger when the model is too confident) and ``tilt_within_2_sigma`` (fraction; the model's
        expectation :data:`WITHIN_2_SIGMA_EXPECTED`).
    """
    t_rel = outputs.imu.t_s - outputs.imu.t_s[0]
    known = np.isfinite(sigma_heading)
    last = int(np.flatnonzero(known)[-1]) if known.any() else None
    out: dict[str, Any] = {
        "tilt_sigma_rms_deg": math.degrees(float(np.sqrt(np.mean(sigma_tilt**2)))),
        "tilt_sigma_max_deg": math.degrees(float(np.max(sigma_tilt))),
        "heading_sigma_deg": None if last is None else math.degrees(float(sigma_heading[last])),
        "heading_observable_until_s": None if known.all() else float(t_rel[int(np.argmin(known))]),
    }
    truth = outputs.truth_at_samples
    if truth is not None and truth.valid.any():
        ok = truth.valid
        err = evaluate.tilt_error(quat.to_matrix(q_world_body[ok]), truth.R_world_true[ok])
        out["tilt_error_over_sigma"] = float(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(sigma_tilt[ok] ** 2)))
        out["tilt_within_2_sigma"] = float(np.mean(err <= 2.0 * sigma_tilt[ok]))
        out["tilt_within_2_sigma_expected"] = WITHIN_2_SIGMA_EXPECTED
    return out


def format_uncertainty_csv(t_s: Array, sigma_tilt: Array, sigma_heading: Array) -> str:
    """``uncertainty.csv``: header ``t_s,tilt_sigma_deg,heading_sigma_deg``, one row per IMU sample (the heading
    column empty where unobservable)."""
    lines = ["t_s,tilt_sigma_deg,heading_sigma_deg"]
    tilt, heading = np.degrees(sigma_tilt), np.degrees(sigma_heading)
    for t, a, b in zip(np.asarray(t_s, dtype=float), tilt, heading, strict=True):
        lines.append(f"{t:.6f},{a:.6g}," + ("" if not np.isfinite(b) else f"{b:.6g}"))
    return "\n".join(lines) + "\n"
