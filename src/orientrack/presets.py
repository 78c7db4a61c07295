"""Solver settings that follow from what is known about the input: the calibration's source and the sensor."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from orientrack import io, trajectory
from orientrack.errors import OrientrackError

SOLVER_PRESETS: dict[str, dict[str, Any]] = {
    # Datasheet scales are 5-10 % off on the ECE276A rig (a fit against VICON gives 0.92, 0.95, 1.03): the
    # gyro residual's sigma grows with the rate, so the accelerometer may correct fast turns (set 6 tilt
    # 11.9 -> 1.6 deg).
    "datasheet": {"gyro_scale_sigma": 0.05},
    # A calibration learned from motion capture: the specific-force model (world velocity state, sigma_v 0.1 m/s)
    # lets only the low-frequency accelerometer inform tilt (ECE276A leave-one-out tilt: set 4 1.01 -> 0.95,
    # set 5 1.80 -> 1.29 deg, median 0.89 -> 0.83).
    # Across gyro dropouts the accelerometer is the only tilt information: its gravity residual keeps sigma
    # <= 0.1 g there (set 5 tilt 1.29 -> 1.18 deg, set 4 0.95 -> 0.90; segment-aligned max 1.43 -> 1.33).
    # (These figures were scored with the closest VICON frame in the past; with the slerped truth that scores now
    # use, set 5 tilt is 1.007 deg.)
    "learned": {"velocity_prior_m_s": 0.1, "dropout_acc_noise_g": 0.1},
    # BROAD: gyro samples describe the period ending at them; the trials include vibration and taps, so the
    # gravity residual is also trusted less where the accelerometer spreads about its local mean (median
    # tilt over the 8 trials 0.89 -> 0.64 deg); the specific-force model brings it to 0.51 deg (worst trial
    # 1.15 -> 0.62; offlineVQF 0.51). Its accelerometer sample t is rotated by R_t, as in the gravity residual
    # and in offlineVQF (pairing it with R_{t-1} left trial 15 with a 0.06 deg larger world tilt offset: tilt
    # 0.61 vs offlineVQF's 0.56); its sigma grows where the specific force jumps within a step (the taps of
    # trial 24: tilt 0.54 -> 0.51); the gyro bias is a slow random walk (4e-5 rad/s per sqrt s), re-measured at
    # every rest (offlineVQF's bias also drifts; heading 04 3.94 -> 3.92, 15 1.50 -> 1.47 deg).
    # A log that comes calibrated (CSV), from any IMU: what the learned calibration uses, the specific-force
    # model and the accelerometer's tilt across dropouts, none of it specific to one sensor.
    # Its bias state is the gyro's whole bias, not a correction to one measured at rest: its prior is as wide as
    # a MEMS gyro's turn-on bias (0.05 rad/s). With the default 0.005 a 0.03 rad/s bias was held a tenth short
    # of its value through a 3 s rest (synthetic CSV logs, benchmarks/csv_no_rest.py).
    "calibrated": {"velocity_prior_m_s": 0.1, "dropout_acc_noise_g": 0.1, "bias_prior_rad_s": 0.05},
    "broad": {
        "gyro_timing": io.BROAD_GYRO_TIMING,
        "gyro_scale_sigma": 0.05,
        "acc_local_std_factor": 6.0,
        "velocity_prior_m_s": 0.1,
        "inertial_acc_timing": "forward",
        "inertial_step_change_factor": 0.5,
        "bias_random_walk_rad_s2": 4e-5,
    },
}
"""Solver settings that follow from what is known about the input (calibration source, sensor), applied by
``track`` and ``bench`` to the fields the user's options leave at their defaults (:func:`preset_options`);
``orientrack.trajectory.SolverOptions`` holds the rest."""


BIAS_PRIOR_UNMEASURED_RAD_S = 0.05
"""σ of the prior on the gyro bias correction (at least) when the log's gyro bias was not measured at rest (a raw
log in motion from its first samples with no rest later: :attr:`orientrack.calibration.StaticInterval.
gyro_bias_at_rest`). The correction's zero is then the mean rate of moving samples, no measurement, and the
accelerometer must find the bias; the default σ (0.005 rad/s) holds it there. ``python benchmarks/no_rest.py``
(synthetic logs, eight seeds), GN's median heading-aligned error: without any rest 24.3 -> 4.6 deg (this prior);
0.15 s of rest at the start 5.5 -> 2.5 deg (the rest before the first motion, or this prior where it is under
0.1 s)."""


def unmeasured_bias_options(
    options: trajectory.SolverOptions, user: trajectory.SolverOptions | None = None
) -> trajectory.SolverOptions:
    """The options for a log whose gyro bias was not measured at rest: the bias prior widened to at least
    :data:`BIAS_PRIOR_UNMEASURED_RAD_S`, unless ``user`` (the options as the user gave them) sets a bias prior of
    its own."""
    if user is not None and user_set(user, "bias_prior_rad_s"):
        return options
    return replace(options, bias_prior_rad_s=max(options.bias_prior_rad_s, BIAS_PRIOR_UNMEASURED_RAD_S))


_DEFAULTS = trajectory.SolverOptions()


def user_set(options: trajectory.SolverOptions, name: str) -> bool:
    """Whether ``options`` sets field ``name`` to something other than its default (the user's choice)."""
    return bool(getattr(options, name) != getattr(_DEFAULTS, name))


def preset_options(options: trajectory.SolverOptions | None, kind: str) -> trajectory.SolverOptions:
    """The options for one kind of input: the preset's value for every field of it that ``options`` leaves at its
    default; a field the user set to anything else keeps the user's value (so a sweep or an ablation over a preset
    field is honoured; to run without presets at all, pass the options to the solver directly, or
    ``TrackConfig(use_preset=False)`` / ``run_bench(use_preset=False)`` / ``--no-preset``).

    Args:
        options: the user's options (None: defaults).
        kind: a key of :data:`SOLVER_PRESETS`.
    Returns:
        SolverOptions.
    Raises:
        OrientrackError: ``kind`` is not a preset.
    """
    if kind not in SOLVER_PRESETS:
        raise OrientrackError(f"expected a preset in {sorted(SOLVER_PRESETS)}, got {kind!r}")
    base = options or trajectory.SolverOptions()
    chosen = {k: v for k, v in SOLVER_PRESETS[kind].items() if not user_set(base, k)}
    return replace(base, **chosen)
