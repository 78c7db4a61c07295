"""Noise levels from the solve's own residuals: variance-component estimation (VCE), specific-force model.

Every σ of the "full" cost with the specific-force model is a fixed number (gyro σ_ω from rest samples, the
gravity σ_a and its inflation, σ_f and σ_v). :func:`refine` re-estimates the scale of each residual family k
from the solution by the classical variance-component (Helmert / Förstner) step and re-solves from the
previous solution:

    σ_k² ← σ_k² Ω_k / r_k,   Ω_k = Σ_i w_i |r_i|² (whitened squared residuals of family k),
    r_k = n_k - tr(H⁻¹ H_k)   (its redundancy: residual count minus the share of the states it determines),

with H = Σ_k H_k the Gauss-Newton matrix at the solution (IRLS weights included) and H_k family k's part
(H minus H with family k's weights zeroed). Dividing by the redundancy, not by n_k, matters: the trajectory
has about as many states as there are gyro residuals, so whitened residual RMS values alone are far below 1
whatever the true noise. The traces are exact: H is block tridiagonal (with the bias as a dense border), so
the blocks of H⁻¹ that H_k touches come from one forward-backward pass (:func:`_selected_inverse`) and a
low-rank border correction. The families (:data:`FAMILIES`): "gyro" (gyro residuals on valid steps and the
zero-rate rest pseudo-measurements), "gravity" (per-sample gravity residuals, two degrees of freedom each) and
"specific_force" (velocity residuals and the velocity prior with one common scale: the velocity states absorb
nearly all of the velocity residuals, whose own redundancy is close to zero, so their own σ is poorly
determined). The priors on q_0 and on the bias keep their σ.

The estimate is maximum likelihood only for white noise. On BROAD the errors are not white (scale, timing,
linear acceleration): one step (constant bias) multiplies σ_ω by 0.38-0.43 and σ_a by 0.08-0.17 on every
trial, toward the sensors' white noise, and the tilt error grows on 6 of 8 trials, so no preset turns it on.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack.errors import OrientrackError
from orientrack.trajectory import banded, inertial
from orientrack.trajectory.options import SolverOptions

Array = NDArray[np.float64]

FAMILIES = ("gyro", "gravity", "specific_force")
_FACTOR_BOUNDS = (1e-3, 1e3)  # a family's variance factor per round is clipped to this range
_GRAVITY_DOF = 2  # a unit-vector residual â - Rᵀe_z has two degrees of freedom per sample


@dataclass(frozen=True)
class NoiseScales:
    """One VCE step, per family in :data:`FAMILIES` order.

    Attributes:
        variance_factor: (3,) σ²_new / σ²_old (clipped to [1e-3, 1e3]).
        omega: (3,) whitened squared residual sums Ω_k.
        count: (3,) scalar residual counts n_k.
        redundancy: (3,) estimated redundancies r_k = n_k - tr(H⁻¹ H_k) (at least 1).
    """

    variance_factor: Array
    omega: Array
    count: Array
    redundancy: Array


@contextmanager
def _without(p: Any, term: inertial.InertialTerm, family: str) -> Iterator[None]:
    """Temporarily zero one family's weights in the problem and the term."""
    saved: list[tuple[Any, str, Any]] = []

    def swap(obj: Any, name: str, value: Any) -> None:
        saved.append((obj, name, getattr(obj, name)))
        setattr(obj, name, value)

    if family == "gyro":
        swap(p, "w_gyro", np.where(p.gyro_valid, 0.0, p.w_gyro))
        if p.w_rest is not None:
            swap(p, "w_rest", np.zeros_like(p.w_rest))
    elif family == "gravity":
        swap(p, "w_acc", np.zeros_like(p.w_acc))
    else:
        swap(term, "w_vel", np.zeros_like(term.w_vel))
        swap(term, "w_prior", np.zeros_like(term.w_prior))
    try:
        yield
    finally:
        for obj, name, value in reversed(saved):
            setattr(obj, name, value)


def _selected_inverse(A: Array, U: Array) -> tuple[Array, Array]:
    """Diagonal and first off-diagonal blocks of H⁻¹ for a block-tridiagonal SPD H.

    Forward Schur complements S_t = A_t - U_{t-1}ᵀ S_{t-1}⁻¹ U_{t-1}, then backward
    Σ_{t,t+1} = -S_t⁻¹ U_t Σ_{t+1,t+1} and Σ_{t,t} = S_t⁻¹ + S_t⁻¹ U_t Σ_{t+1,t+1} U_tᵀ S_t⁻¹ (O(T M³)).

    Args:
        A: (T, M, M) diagonal blocks H[t, t]; U: (T-1, M, M) blocks H[t, t+1].
    Returns:
        Σ_diag (T, M, M), Σ_upper (T-1, M, M) (Σ_upper[t] = H⁻¹[t, t+1]).
    """
    T = A.shape[0]
    G = np.empty_like(A)  # S_t⁻¹
    G[0] = np.linalg.inv(A[0])
    for t in range(1, T):
        G[t] = np.linalg.inv(A[t] - U[t - 1].T @ G[t - 1] @ U[t - 1])
    diag = np.empty_like(A)
    upper = np.empty_like(U)
    diag[-1] = G[-1]
    for t in range(T - 2, -1, -1):
        K = G[t] @ U[t]
        upper[t] = -K @ diag[t + 1]
        diag[t] = G[t] - upper[t] @ K.T
    return diag, upper


def _blocks(lin: tuple[Any, ...]) -> tuple[Array, Array, Array | None, Array | None]:
    """(T, M, M) diagonal and (T-1, M, M) upper blocks, (T, M, k) border and (k, k) corner of a linearisation."""
    A, U, _, border, Dg = lin
    A = np.ascontiguousarray(A.transpose(2, 0, 1))
    U = np.ascontiguousarray(U.transpose(2, 0, 1))
    if border is None:
        return A, U, None, None
    k = border.shape[1]
    return A, U, np.ascontiguousarray(border.transpose(2, 0, 1)), np.array(Dg[:k])


def _block_matvec(A: Array, U: Array, X: Array) -> Array:
    """H X for the block-tridiagonal H (blocks as :func:`_blocks`) and X (T, M, k)."""
    Y = np.einsum("tij,tjk->tik", A, X)
    Y[:-1] += np.einsum("tij,tjk->tik", U, X[1:])
    Y[1:] += np.einsum("tji,tjk->tik", U, X[:-1])
    return Y


def _block_solve(A: Array, U: Array, Bc: Array) -> Array:
    """H⁻¹ B for the block-tridiagonal H and B (T, M, k), by a banded Cholesky."""
    T, M, _ = A.shape
    ab = banded.to_band(A.transpose(1, 2, 0), U.transpose(1, 2, 0), bandwidth=2 * M - 1)
    x = banded.solve_band(ab, np.asfortranarray(Bc.reshape(T * M, -1)))
    return x.reshape(T, M, -1)


def _context(
    p: Any, term: inertial.InertialTerm, fields: dict[str, Any]
) -> tuple[inertial._Context, inertial._State]:
    if term.w_kin is not None:
        raise OrientrackError("expected the specific-force model without a position state for adapt_noise")
    bias = fields["bias_rad_s"]
    if bias is not None and np.ndim(bias) != 1:
        raise OrientrackError("expected a constant or no gyro bias for adapt_noise, got a random walk")
    if fields.get("gyro_scale") is not None:
        raise OrientrackError("expected no gyro-scale state for adapt_noise")
    q = np.ascontiguousarray(np.asarray(fields["q_world_body"]).T)
    v = np.ascontiguousarray(np.asarray(fields["velocity_m_s"]).T) / inertial.G_M_S2
    empty = np.zeros((3, 0))
    ctx = inertial._Context(p, term, empty, empty, None)
    return ctx, inertial._State(q, None if bias is None else np.array(bias, dtype=float), None, v)


def noise_scales(p: Any, term: inertial.InertialTerm, fields: dict[str, Any]) -> NoiseScales:
    """The VCE variance factors of the residual families at a solution of the specific-force model.

    Args:
        p: the gauss_newton problem with its current weights; term: its specific-force term (no position
            state).
        fields: what :func:`inertial.levenberg_marquardt` returned for them (q_world_body (T, 4), bias_rad_s
            (3,) or None, velocity_m_s (T, 3)).
    Returns:
        :class:`NoiseScales`.
    Raises:
        OrientrackError: a position state, a random-walk bias or a gyro-scale state (not supported).
    """
    ctx, x = _context(p, term, fields)
    ev, r, R, _ = inertial.evaluate(ctx, x)
    A, U, C, D = _blocks(inertial.linearize(ctx, x, ev, r, R))
    diag, upper = _selected_inverse(A, U)
    X = S_inv = None
    if C is not None and D is not None:
        X = _block_solve(A, U, C)  # Hb⁻¹ C: H⁻¹ = [Hb⁻¹ + X S⁻¹ Xᵀ, -X S⁻¹; ·, S⁻¹], S = D - Cᵀ X
        S_inv = np.linalg.inv(D - np.einsum("tik,til->kl", C, X))

    valid = p.gyro_valid & (p.w_gyro > 0)
    omega = np.zeros(len(FAMILIES))
    count = np.zeros(len(FAMILIES))
    omega[0] = float(np.einsum("n,in,in->", np.where(valid, p.w_gyro, 0.0), ev.e, ev.e))
    count[0] = 3.0 * float(np.sum(valid))
    if p.w_rest is not None and x.b is not None:
        rate = p.omega_c - x.b[:, None]
        omega[0] += float(np.einsum("n,in,in->", p.w_rest, rate, rate))
        count[0] += 3.0 * float(np.sum(p.w_rest > 0))
    omega[1] = float(np.einsum("n,in,in->", p.w_acc * ev.irls, ev.r, ev.r))
    count[1] = _GRAVITY_DOF * float(np.sum(p.w_acc > 0))
    assert r is not None and x.v is not None
    omega[2] = float(
        np.einsum("n,in,in->", term.w_vel, r, r) + np.einsum("n,in,in->", term.w_prior, x.v, x.v)
    )
    count[2] = 3.0 * float(np.sum(term.w_vel > 0) + np.sum(term.w_prior > 0))

    trace = np.zeros(len(FAMILIES))
    for i, family in enumerate(FAMILIES):
        with _without(p, term, family):
            ev_i, r_i, R_i, _ = inertial.evaluate(ctx, x)
            A_o, U_o, C_o, D_o = _blocks(inertial.linearize(ctx, x, ev_i, r_i, R_i))
        A_k, U_k = A - A_o, U - U_o  # family k's part of H
        tr = float(np.einsum("tij,tji->", diag, A_k) + 2.0 * np.einsum("tij,tij->", upper, U_k))
        if X is not None and S_inv is not None and C is not None and D is not None:
            assert C_o is not None and D_o is not None
            HkX = _block_matvec(A_k, U_k, X)
            tr += float(np.einsum("kl,tik,til->", S_inv, X, HkX))
            tr -= 2.0 * float(np.einsum("kl,tik,til->", S_inv, X, C - C_o))
            tr += float(np.einsum("kl,lk->", S_inv, D - D_o))
        trace[i] = tr
    inertial.evaluate(ctx, x)  # the problem's caches back at the solution's weights
    redundancy = np.maximum(count - trace, 1.0)
    factor = np.clip(omega / redundancy, *_FACTOR_BOUNDS)
    return NoiseScales(factor, omega, count, redundancy)


def apply_scales(p: Any, term: inertial.InertialTerm, scales: NoiseScales) -> None:
    """Divide each family's weights by its variance factor, in place (σ_k² ← σ_k² × factor_k)."""
    f = scales.variance_factor
    p.w_gyro = np.where(p.gyro_valid, p.w_gyro / f[0], p.w_gyro)
    if p.w_rest is not None:
        p.w_rest = p.w_rest / f[0]
    p.w_acc = p.w_acc / f[1]
    term.w_vel = term.w_vel / f[2]
    term.w_prior = term.w_prior / f[2]


def refine(
    p: Any,
    term: inertial.InertialTerm,
    fields: dict[str, Any],
    options: SolverOptions,
    progress: Callable[[int, int, float], None] | None = None,
) -> dict[str, Any]:
    """``options.adapt_noise`` rounds of VCE, each followed by a re-solve from the previous solution.

    Args:
        p, term: the problem and specific-force term ``fields`` was solved on (their weights are changed).
        fields: the first solve's result fields (:func:`inertial.levenberg_marquardt`).
        options: the solve's options.
        progress: passed to each re-solve.
    Returns:
        The last solve's fields, with iterations and seconds summed over all solves (the VCE included) and
        ``noise_sigma_factor``: (3,) the total factor on each family's σ (:data:`FAMILIES` order).
    """
    start = time.perf_counter()
    iterations = int(fields["iterations"])
    solve_seconds = float(fields["seconds"])
    total = np.ones(len(FAMILIES))
    for _ in range(options.adapt_noise):
        scales = noise_scales(p, term, fields)
        apply_scales(p, term, scales)
        total *= scales.variance_factor
        p.b_init = (
            np.zeros(3) if fields["bias_rad_s"] is None else np.array(fields["bias_rad_s"], dtype=float)
        )
        fields = inertial.levenberg_marquardt(p, term, np.asarray(fields["q_world_body"]), options, progress)
        iterations += int(fields["iterations"])
    fields["iterations"] = iterations
    fields["seconds"] = solve_seconds + time.perf_counter() - start
    fields["noise_sigma_factor"] = np.sqrt(total)
    return fields
