"""Tuning knobs and results of the trajectory solvers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

COSTS = ("original", "full")
SOLVERS = ("gyro", "pgd", "gn")
ROBUST_LOSSES = ("huber", "cauchy", None)
GYRO_TIMINGS = ("forward", "backward")
ACC_TIMINGS = ("forward", "backward", "trapezoid")


@dataclass(frozen=True)
class SolverOptions:
    """Knobs of :func:`orientrack.trajectory.solve`; every default is the recommended setting.

    The "full" defaults were chosen on real data (ECE276A train sets 1-9 against VICON and 8 BROAD trials
    against optical truth, heading-aligned RMS error; benchmarks/solver_speed.py and the report give the
    numbers): a Cauchy gravity loss with magnitude gating resists the linear accelerations of the BROAD
    translation / tapping trials, and a tight bias prior keeps the weakly observable bias component along
    gravity from drifting the heading when the body mostly translates.

    For a gyro whose scale may be off (a datasheet calibration) or a vibrating accelerometer, try
    ``gyro_scale_sigma=0.05, acc_local_std_factor=6.0``: on BROAD (backward timing) the median tilt error
    drops from 0.89 to 0.64 deg, on ECE276A set 6 with the datasheet calibration (scales 9-12 % off) from
    12.5 to 3.9 deg. Both are off by default: on the calibrated ECE276A leave-one-out runs they raise the
    set 5 / set 9 tilt error (1.80 -> 2.14, 0.53 -> 0.87 deg), and with an exact gyro they cost bias precision.

    Attributes:
        max_iterations: iteration cap; None means 1000 for "pgd" and 50 for "gn".
        tolerance: stop when the cost decrease is below this: absolute |Δc| for "pgd" (as in the original
            project), relative Δc/c for "gn".
        step_tolerance: "gn" stops when the largest update component is below this (rad).
        gradient_tolerance: "gn" stops when the gradient's largest component is below this times (1 + cost).
        step_size: "pgd" gradient step in R^4.
        cost: "original" (the ECE276A cost exactly: unit weights, no robust loss, no bias, q_0 = identity
            fixed) or "full" (weights, robust gravity loss, bias state, prior on q_0). "pgd" always minimises
            the original cost.
        gyro_noise_rad_s: gyro rate noise per sample σ_ω (rad/s); the gyro residual over Δt is weighted by
            1/(σ_ω Δt). None (default): 2.5 × the gyro std on detected rest samples, clamped to
            [0.002, 0.05] (0.02 when no rest is found), see ``problem.gyro_noise_from_rest``; larger than
            the sensor noise on purpose, to cover quantisation, scale and timing errors.
        gyro_scale_sigma: relative gyro scale / misalignment uncertainty s (dimensionless): the gyro residual
            of step t gets σ_t² = σ_ω² + (s ‖ω_t‖)², so fast rotations, where a scale error of a few percent
            dominates the rate error, are trusted less and the accelerometer can correct them (a datasheet
            calibration is often 5-10 % off). ‖ω_t‖ is taken of the rate averaged over 1 s, so vibration
            (large, zero-mean rates) does not count as scale uncertainty. 0 disables it.
        acc_noise_g: accelerometer noise per sample (g), gravity residual weight 1/σ_a.
        robust_loss: "huber", "cauchy" or None, applied to the whitened gravity residual (IRLS).
        robust_scale: robust threshold in whitened units (multiples of the effective σ_a).
        acc_magnitude_sigma: samples whose |a| deviates from 1 g get σ_eff² = σ_a² + (κ (|a| - 1))², κ this
            value (g per g); None disables it. A reading of 1.2 g is then trusted about 20 κ/σ_a times less.
        acc_local_std_factor: k; the gravity residual variance gets (k sd_t)², sd_t the RMS deviation of the
            accelerometer from its 0.2 s moving average around t (vibration, taps, jerky translation): there
            the specific force is not gravity and the per-sample white-noise model would over-trust it.
            0 disables it.
        estimate_bias: estimate the gyro bias as a state ("full" only).
        bias_prior_rad_s: σ of a zero-mean prior on the bias correction (keeps it well posed when the motion
            does not excite every axis).
        bias_random_walk_rad_s2: None for a constant bias; otherwise σ of a bias random walk (rad/s per √s),
            which makes the bias a per-sample state.
        rest_detection: with a bias state, detect standstill windows (:func:`detect_rest`: |ω| < 0.04 rad/s
            and accelerometer std < 0.02 g over ``rest_window_s``) and add the zero-rate pseudo-measurement
            ω_t - b = 0 (σ = gyro_noise_rad_s) there: the only information on the bias component along
            gravity when the body does not rotate.
        rest_window_s: window of the rest detector, s.
        gyro_timing: "full" cost only. "forward" integrates ω_t over [t, t+1] (the original project's
            zero-order hold); "backward" uses ω_{t+1} there, for sensors whose sample describes the interval
            ending at it (BROAD). The original cost and integrate_gyro always use "forward".
        dropout_rate_sigma_rad_s: across gyro dropouts the gyro residual is replaced by a zero-rotation prior
            Log(q_{t+1}* q_t) with σ = this × Δt; weak, so the accelerometer carries the tilt through the gap
            while the heading is interpolated.
        heading_prior_rad, tilt_prior_rad: σ of the prior on q_0 around its initial value (tilt from the first
            accelerometer sample, zero heading) for the "full" cost; heading is the gauge, tilt is observed.
        initial_damping: first Levenberg-Marquardt damping λ (Marquardt scaling: H + λ diag H). Small on
            purpose: diag H is dominated by the gyro chain's weights (1/(σ_ω Δt)², ~3e9 on BROAD's 286 Hz),
            which do not resist slow, trajectory-wide corrections (heading, bias), so a larger λ damps exactly
            those steps (BROAD, default cost: 1e-8 took 4-6 iterations and stopped up to 0.05 deg from the
            minimum; 1e-10 takes 3-4 and stops within 0.01 deg). Rejected steps raise it tenfold.
        velocity_prior_m_s: None (default) for the per-sample gravity model alone; otherwise "gn" with the
            "full" cost adds the specific-force model of :mod:`orientrack.trajectory.inertial`: a world
            velocity state driven by R_t a_t - g, with a zero-mean prior of this σ_v (m/s, continuous time,
            per √s), so only the low-frequency part of the accelerometer informs tilt.
        position_prior_m: with the specific-force model, None or σ_p (m) of a zero-mean prior on a world
            position state, linked to the velocity by p_{t+1} - p_t - v_t Δt (σ = velocity_prior_m_s, per √s):
            the body stays near where it started, a second, bounded integral of the specific force.
        inertial_acc_timing: "forward" (the step [t, t+1] integrates R_t a_t), "backward" (R_t a_{t+1}: the
            sample describes the interval ending at it, as ``gyro_timing="backward"``) or "trapezoid"
            (½ (R_t a_t + R_{t+1} a_{t+1})).
        inertial_acc_noise_g: σ_f of the specific force in the velocity residual (g per sample).
        gyro_scale_prior: None (default) or σ_s of a zero-mean prior on a per-axis gyro scale correction
            state s (rates ω + s ⊙ ω̄, ω̄ the 1 s average; a 3-column border next to the constant bias), for
            inputs whose gyro calibration is uncertain; not with a random-walk bias. The result's
            ``gyro_scale`` is 1 + s. Off in every preset: the scale of rotations about gravity is not observed
            by a 6-axis IMU, so it moves heading freely (BROAD, σ_s 0.02: trial 04 heading 3.95 -> 2.18 deg,
            trial 08 7.74 -> 12.91 deg).
        inertial_gravity_scale: with the specific-force model, the per-sample gravity residual's weight is
            multiplied by this (0 drops it; 1 keeps it as without the model).
        dropout_acc_noise_g: with the specific-force model and a dropout mask, None or a cap σ (g) on the
            gravity residual's effective σ on the gyro-dropout samples (and the sample before each): there the
            accelerometer is the only tilt information, so the magnitude and local-spread inflation, which
            assume the gyro carries tilt through linear accelerations, are lifted to at most this (ECE276A
            leave-one-out, "learned" preset, 0.1: set 5 tilt 1.29 -> 1.18 deg, set 4 0.95 -> 0.90).
        inertial_step_change_factor: c; with the specific-force model, the velocity residual of step t gets
            σ_f,t² = σ_f² + (c |R_{t+1} a_{t+1} - R_t a_t|)² (the specific force's change across the step, from
            the measured rates; see :func:`orientrack.trajectory.inertial.step_change_weights`): the one-sample
            integration's error grows with it, so taps and jerks count less. 0 disables it.
        covariance: "gn" with the "full" cost only (the original cost's unit weights make its inverse Gauss-Newton
            matrix no covariance): also compute each sample's orientation covariance at the solution
            (``SolveResult.orientation_cov``; :func:`orientrack.trajectory.gauss_newton.orientation_covariance`),
            one more linearisation and an O(T) block recursion (0.8-2.5 s on BROAD's 53-61k samples with 9
            states each: ``benchmarks/uncertainty.py``).
    """

    max_iterations: int | None = None
    tolerance: float = 1e-6
    step_tolerance: float = 1e-10
    gradient_tolerance: float = 1e-10
    step_size: float = 1e-3
    cost: str = "full"
    gyro_noise_rad_s: float | None = None
    gyro_scale_sigma: float = 0.0
    acc_noise_g: float = 0.03
    robust_loss: str | None = "cauchy"
    robust_scale: float = 2.0
    acc_magnitude_sigma: float | None = 5.0
    acc_local_std_factor: float = 0.0
    estimate_bias: bool = True
    bias_prior_rad_s: float = 0.005
    bias_random_walk_rad_s2: float | None = None
    rest_detection: bool = True
    gyro_timing: str = "forward"
    rest_window_s: float = 0.5
    dropout_rate_sigma_rad_s: float = 1.0
    heading_prior_rad: float = 1e-3
    tilt_prior_rad: float = 1.0
    initial_damping: float = 1e-10
    velocity_prior_m_s: float | None = None
    position_prior_m: float | None = None
    inertial_acc_noise_g: float = 0.03
    inertial_acc_timing: str = "forward"
    inertial_gravity_scale: float = 1.0
    dropout_acc_noise_g: float | None = None
    gyro_scale_prior: float | None = None
    inertial_step_change_factor: float = 0.0
    covariance: bool = False


@dataclass(frozen=True)
class SolveResult:
    """What a solver returns.

    Attributes:
        q_world_body: (T, 4) wxyz unit quaternions, sign-continuous.
        solver: "gyro", "pgd" or "gn".
        cost_history: (n,) cost of the objective minimised, at the start and after every iteration.
        final_cost: last entry of cost_history.
        final_original_cost: the original ECE276A cost of q_world_body (with dropout samples' rates zeroed).
        iterations: iterations run.
        seconds: wall time of the solve alone (no input checks, no final original cost).
        gradient_norm: 2-norm of the gradient of the minimised cost with respect to right perturbations
            (and bias) at the result, so "pgd" and "gn" are comparable.
        bias_rad_s: estimated gyro bias correction: (3,) constant, (T, 3) random walk, or None. The
            corrected rate is omega_body_rad_s - bias_rad_s.
        converged: a stopping criterion other than the iteration cap fired.
        message: which criterion stopped the solver, plus notes (skipped samples).
        velocity_m_s: (T, 3) world velocity of the specific-force model (``velocity_prior_m_s`` set), else None.
        gyro_scale: (3,) estimated per-axis gyro scale factor 1 + s (``gyro_scale_prior`` set), else None.
        orientation_cov: (T, 3, 3) with ``covariance`` ("gn"): each sample's orientation covariance, rad², in
            the body axes of the right perturbation q_t exp(δ/2) (the noise model's: as trustworthy as its σs;
            :func:`orientrack.evaluate.tilt_heading_sigma` turns it into tilt and heading σ), else None.
    """

    q_world_body: Array
    solver: str
    cost_history: Array
    final_cost: float
    final_original_cost: float
    iterations: int
    seconds: float
    gradient_norm: float
    bias_rad_s: Array | None
    converged: bool
    message: str
    velocity_m_s: Array | None = None
    gyro_scale: Array | None = None
    orientation_cov: Array | None = None
