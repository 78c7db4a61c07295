"""Orientation trajectories from calibrated IMU samples: the cost and the solvers that minimise it.

- :func:`integrate_gyro`: gyro-only dead reckoning.
- :func:`original_cost`: the ECE276A PR1 objective and its exact R^4 gradient.
- :func:`solve`: "gyro" (integration), "pgd" (projected gradient descent on the original cost, as in the
  original project) or "gn" (Levenberg-Marquardt on SO(3) with an O(T) banded solve; ``cost="full"`` adds
  noise weights, a robust gravity loss, a gyro-bias state and a dropout prior; optionally the specific-force
  model and a gyro-scale state of :mod:`orientrack.trajectory.inertial`); with ``covariance`` each sample's
  orientation covariance at the solution.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack.data import ImuSamples
from orientrack.errors import OrientrackError
from orientrack.trajectory import inertial
from orientrack.trajectory.cost import original_cost, tangent_gradient
from orientrack.trajectory.gauss_newton import levenberg_marquardt
from orientrack.trajectory.integrate import integrate_gyro
from orientrack.trajectory.options import (
    ACC_TIMINGS,
    COSTS,
    GYRO_TIMINGS,
    ROBUST_LOSSES,
    SOLVERS,
    SolveResult,
    SolverOptions,
)
from orientrack.trajectory.pgd import projected_gradient_descent
from orientrack.trajectory.problem import build_problem
from orientrack.trajectory.rest import detect_rest

__all__ = [
    "SolveResult",
    "SolverOptions",
    "detect_rest",
    "integrate_gyro",
    "original_cost",
    "solve",
]

Array = NDArray[np.float64]


def _check_options(options: SolverOptions) -> None:
    if options.cost not in COSTS:
        raise OrientrackError(f"expected cost in {COSTS}, got {options.cost!r}")
    if options.gyro_timing not in GYRO_TIMINGS:
        raise OrientrackError(f"expected gyro_timing in {GYRO_TIMINGS}, got {options.gyro_timing!r}")
    if options.inertial_acc_timing not in ACC_TIMINGS:
        raise OrientrackError(
            f"expected inertial_acc_timing in {ACC_TIMINGS}, got {options.inertial_acc_timing!r}"
        )
    if options.robust_loss not in ROBUST_LOSSES:
        raise OrientrackError(f"expected robust_loss in {ROBUST_LOSSES}, got {options.robust_loss!r}")
    if options.max_iterations is not None and options.max_iterations < 0:
        raise OrientrackError(f"expected max_iterations >= 0 or None, got {options.max_iterations}")
    positive = {
        "step_size": options.step_size,
        "acc_noise_g": options.acc_noise_g,
        "robust_scale": options.robust_scale,
        "bias_prior_rad_s": options.bias_prior_rad_s,
        "dropout_rate_sigma_rad_s": options.dropout_rate_sigma_rad_s,
        "heading_prior_rad": options.heading_prior_rad,
        "tilt_prior_rad": options.tilt_prior_rad,
        "rest_window_s": options.rest_window_s,
    }
    optional = [  # checked when set (None = off)
        "bias_random_walk_rad_s2",
        "gyro_noise_rad_s",
        "velocity_prior_m_s",
        "gyro_scale_prior",
        "dropout_acc_noise_g",
    ]
    if options.velocity_prior_m_s is not None:  # the specific-force model's own settings
        positive["inertial_acc_noise_g"] = options.inertial_acc_noise_g
        optional.append("position_prior_m")
    positive.update({name: getattr(options, name) for name in optional if getattr(options, name) is not None})
    for name in (
        "gyro_scale_sigma",
        "acc_local_std_factor",
        "inertial_gravity_scale",
        "inertial_step_change_factor",
    ):
        value = getattr(options, name)
        if not (np.isfinite(value) and value >= 0):
            raise OrientrackError(f"expected SolverOptions.{name} >= 0, got {value!r}")
    for name, value in positive.items():
        if not (np.isfinite(value) and value > 0):
            raise OrientrackError(f"expected SolverOptions.{name} > 0, got {value!r}")


def _check_imu(
    imu: ImuSamples, dropout_mask: ArrayLike | None
) -> tuple[Array, Array, Array, NDArray[np.bool_] | None]:
    t = np.asarray(imu.t_s, dtype=float)
    w = np.asarray(imu.omega_body_rad_s, dtype=float)
    a = np.asarray(imu.acc_body_g, dtype=float)
    if t.ndim != 1 or t.shape[0] < 2 or w.shape != (t.shape[0], 3) or a.shape != (t.shape[0], 3):
        raise OrientrackError(
            "expected ImuSamples with t_s (T,), omega_body_rad_s (T, 3), acc_body_g (T, 3), T >= 2, "
            f"got {t.shape}, {w.shape}, {a.shape}"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise OrientrackError("expected finite, strictly increasing t_s")
    mask = None
    if dropout_mask is not None:
        mask = np.asarray(dropout_mask)
        if mask.shape != t.shape or mask.dtype != bool:
            raise OrientrackError(
                f"expected dropout_mask a bool array of shape {t.shape}, got {mask.dtype} {mask.shape}"
            )
    return t, w, a, mask


def _continuous(q: Array) -> Array:
    """Flip signs so consecutive quaternions have a positive dot product."""
    dots = np.einsum("ni,ni->n", q[1:], q[:-1])
    flips = np.concatenate([[False], dots < 0])
    sign = np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)
    return q * sign[:, None]


def solve(
    imu: ImuSamples,
    solver: str = "gn",
    options: SolverOptions | None = None,
    dropout_mask: ArrayLike | None = None,
    progress: Callable[[int, int, float], None] | None = None,
) -> SolveResult:
    """Estimate q_world_body at every IMU sample.

    Args:
        imu: calibrated samples (T >= 2).
        solver: "gyro" (integration from identity), "pgd" (original cost, from the gyro integration) or
            "gn" (Levenberg-Marquardt on ``options.cost``).
        options: knobs; None means :class:`SolverOptions` defaults.
        dropout_mask: (T,) bool, True where the gyro output was locked (invalid). Integration and the original
            cost treat those samples as "no rotation"; the full cost drops their gyro residuals and bridges
            the gap with a weak smoothness prior.
        progress: called as progress(iteration, max_iterations, cost) after each iteration.
    Returns:
        :class:`SolveResult`.
    Raises:
        OrientrackError: bad shapes, non-increasing times, unknown solver or option values.
    """
    if solver not in SOLVERS:
        raise OrientrackError(f"expected solver in {SOLVERS}, got {solver!r}")
    options = options or SolverOptions()
    _check_options(options)
    t, w, a, mask = _check_imu(imu, dropout_mask)

    if solver == "pgd" and options.cost != "original":
        options = replace(options, cost="original")
    problem, q_init, n_gyro_skip, n_acc_skip = build_problem(t, w, a, options, mask)
    # Rates as the original cost and integration see them: non-finite and dropout samples zeroed.
    omega_eff = np.where(np.isfinite(w), w, 0.0)
    if mask is not None:
        omega_eff[mask] = 0.0
    notes = []
    if n_gyro_skip:
        notes.append(f"{n_gyro_skip} gyro samples skipped (dropout or non-finite)")
    if n_acc_skip:
        notes.append(f"{n_acc_skip} accelerometer samples skipped (zero or non-finite)")
    acc_clean = np.where(np.isfinite(a), a, 0.0)

    if solver == "gyro":
        start = time.perf_counter()
        q = integrate_gyro(t, omega_eff)
        seconds = time.perf_counter() - start
        cost, grad = original_cost(q, t, omega_eff, acc_clean, return_gradient=True)
        grad[0] = 0.0
        fields: dict[str, Any] = {
            "q_world_body": q,
            "bias_rad_s": None,
            "cost_history": np.array([cost]),
            "iterations": 0,
            "gradient_norm": float(np.linalg.norm(tangent_gradient(q, grad))),
            "seconds": seconds,
            "converged": True,
            "message": "gyro-only integration",
        }
    elif solver == "pgd":
        max_it = options.max_iterations if options.max_iterations is not None else 1000
        q, hist, its, gnorm, seconds, conv, msg = projected_gradient_descent(
            q_init, t, omega_eff, acc_clean, max_it, options.step_size, options.tolerance, progress
        )
        fields = {
            "q_world_body": q,
            "bias_rad_s": None,
            "cost_history": hist,
            "iterations": its,
            "gradient_norm": gnorm,
            "seconds": seconds,
            "converged": conv,
            "message": msg,
        }
    elif options.cost == "full" and (
        options.velocity_prior_m_s is not None or options.gyro_scale_prior is not None
    ):
        term = None
        if options.velocity_prior_m_s is not None:
            rest = None if problem.w_rest is None else problem.w_rest > 0
            term = inertial.build_term(t, a, options, rest)
            term.w_vel = inertial.step_change_weights(
                term, problem.omega, options.inertial_step_change_factor
            )
            if mask is not None and options.dropout_acc_noise_g is not None:
                problem.w_acc = inertial.dropout_gravity_weights(
                    problem.w_acc, mask, options.dropout_acc_noise_g
                )
            problem.w_acc = problem.w_acc * options.inertial_gravity_scale
        fields = inertial.levenberg_marquardt(problem, term, q_init, options, progress)
    else:
        fields = levenberg_marquardt(problem, q_init, options, progress)
    q = _continuous(fields.pop("q_world_body"))
    final_original = original_cost(q, t, omega_eff, acc_clean)
    message = "; ".join([fields.pop("message"), *notes])
    history = fields.pop("cost_history")
    return SolveResult(
        q_world_body=q,
        solver=solver,
        cost_history=history,
        final_cost=float(history[-1]),
        final_original_cost=float(final_original),
        message=message,
        **fields,
    )
