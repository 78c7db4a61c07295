"""Projected gradient descent on the original cost, as in the ECE276A project.

Each iteration takes a gradient step on every q_t (t >= 1) in R^4 with the exact analytic gradient of
:func:`orientrack.trajectory.cost.original_cost`, then renormalises each q_t back onto the unit sphere.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from orientrack import quat
from orientrack.trajectory.cost import original_cost, tangent_gradient

Array = NDArray[np.float64]


def projected_gradient_descent(
    q_init: Array,
    t_s: Array,
    omega_body_rad_s: Array,
    acc_body_g: Array,
    max_iterations: int = 1000,
    step_size: float = 1e-3,
    tolerance: float = 1e-10,
    progress: Callable[[int, int, float], None] | None = None,
) -> tuple[Array, Array, int, float, float, bool, str]:
    """Minimise the original cost by q ← normalize(q - α ∇c), q_0 held fixed.

    Args:
        q_init: (T, 4) wxyz unit quaternions, the start (gyro-only integration).
        t_s, omega_body_rad_s, acc_body_g: as in :func:`original_cost`.
        max_iterations: iteration cap.
        step_size: α.
        tolerance: stop when |c_k - c_{k-1}| < tolerance.
        progress: called as progress(iteration, max_iterations, cost) after each iteration.
    Returns:
        q (T, 4), cost history (n,), iterations, tangent gradient norm at q, seconds, converged, message.
    """
    start = time.perf_counter()
    q = np.array(q_init, dtype=float)
    cost, grad = original_cost(q, t_s, omega_body_rad_s, acc_body_g, return_gradient=True)
    history = [cost]
    converged = False
    message = f"reached max_iterations={max_iterations}"
    it = 0
    for it in range(1, max_iterations + 1):
        grad[0] = 0.0
        q = quat.normalize(q - step_size * grad)
        new_cost, grad = original_cost(q, t_s, omega_body_rad_s, acc_body_g, return_gradient=True)
        history.append(new_cost)
        if progress is not None:
            progress(it, max_iterations, new_cost)
        change = abs(new_cost - cost)
        cost = new_cost
        if not np.isfinite(cost):
            message = "cost became non-finite (step size too large?)"
            break
        if change < tolerance:
            converged = True
            message = f"|Δc| = {change:.3g} < tolerance {tolerance:g}"
            break
    grad[0] = 0.0
    gnorm = float(np.linalg.norm(tangent_gradient(q, grad)))
    seconds = time.perf_counter() - start
    return q, np.asarray(history), it, gnorm, seconds, converged, message
