"""Gyro-only dead reckoning: q_{t+1} = q_t ⊗ exp([0, ω_t Δt_t / 2]).

The running product of T quaternions is sequential by nature; :func:`cumulative_product` evaluates it as a
two-level blocked scan (a short Python loop over block positions, vectorised across blocks, then the same scan
on the block totals) so that 1e6 samples take tens of milliseconds instead of seconds, with the multiplication
order, and hence the rounding behaviour, of the plain left-to-right loop.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack import quat
from orientrack.errors import OrientrackError

Array = NDArray[np.float64]

_LOOP_BELOW = 256


def _loop_product(q: Array) -> Array:
    out = np.empty_like(q)
    acc = quat.identity()
    for i in range(q.shape[0]):
        acc = quat.multiply(acc, q[i])
        acc /= np.linalg.norm(acc)
        out[i] = acc
    return out


def cumulative_product(q: ArrayLike) -> Array:
    """Running Hamilton product P_k = q_0 ⊗ q_1 ⊗ ... ⊗ q_k, renormalised.

    Args:
        q: (N, 4) wxyz unit quaternions.
    Returns:
        (N, 4) wxyz unit quaternions; row k is the product of rows 0..k.
    """
    q = np.asarray(q, dtype=float)
    n = q.shape[0]
    if n <= _LOOP_BELOW:
        return _loop_product(q)
    block = max(16, int(np.sqrt(n)))
    n_blocks = -(-n // block)
    padded = quat.identity((n_blocks * block,))
    padded[:n] = q
    local = padded.reshape(n_blocks, block, 4)
    # Scan inside every block at once: one vectorised step per position in the block.
    for j in range(1, block):
        step = quat.multiply(local[:, j - 1], local[:, j])
        local[:, j] = step / np.linalg.norm(step, axis=-1, keepdims=True)
    totals = cumulative_product(local[:, -1])
    offsets = np.concatenate([quat.identity((1,)), totals[:-1]], axis=0)
    out = quat.multiply(offsets[:, None, :], local).reshape(-1, 4)[:n]
    return quat.normalize(out)


def integrate_gyro(
    t_s: ArrayLike,
    omega_body_rad_s: ArrayLike,
    q0: ArrayLike | None = None,
    dropout_mask: ArrayLike | None = None,
) -> Array:
    """Integrate body rates: q_{t+1} = q_t ⊗ exp([0, ω_t Δt_t / 2]), Δt_t = t_{t+1} - t_t, renormalised.

    Over samples flagged in ``dropout_mask`` (gyro output locked, hence invalid) the orientation is held
    constant ("no rotation"); non-finite rate samples are treated the same way.

    Args:
        t_s: (T,) strictly increasing sample times in s.
        omega_body_rad_s: (T, 3) body angular rate in rad/s (the last sample is not used).
        q0: (4,) wxyz q_world_body at t_0; default identity.
        dropout_mask: (T,) bool, True where the gyro sample is invalid.
    Returns:
        (T, 4) wxyz unit quaternions q_world_body.
    """
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(omega_body_rad_s, dtype=float)
    if t.ndim != 1 or w.shape != (t.shape[0], 3) or t.shape[0] < 1:
        raise OrientrackError(
            f"expected t_s of shape (T,) and omega_body_rad_s of shape (T, 3) with T >= 1, "
            f"got {t.shape} and {w.shape}"
        )
    dt = np.diff(t)
    if not np.all(dt > 0):
        raise OrientrackError("expected strictly increasing t_s, got a non-increasing step")
    valid = np.all(np.isfinite(w[:-1]), axis=-1)
    if dropout_mask is not None:
        mask = np.asarray(dropout_mask, dtype=bool)
        if mask.shape != t.shape:
            raise OrientrackError(f"expected dropout_mask of shape {t.shape}, got {mask.shape}")
        valid &= ~mask[:-1]
    q_start = quat.identity() if q0 is None else np.asarray(q0, dtype=float)
    if q_start.shape != (4,) or not np.isfinite(q_start).all() or np.linalg.norm(q_start) == 0.0:
        raise OrientrackError(f"expected q0 a nonzero finite (4,) wxyz quaternion, got {q_start!r}")
    steps = quat.from_rotvec(np.where(valid[:, None], w[:-1] * dt[:, None], 0.0))
    rel = cumulative_product(np.concatenate([quat.normalize(q_start)[None], steps], axis=0))
    return rel
