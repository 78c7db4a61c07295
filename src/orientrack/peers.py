"""Other projects' orientation filters, wrapped to take :class:`ImuSamples` and return our convention.

Every peer returns ``q_world_body``: (N, 4) wxyz Hamilton unit quaternions, world z up (see
:mod:`orientrack.conventions`). The peers are the ``bench`` extra and are imported lazily.

- ``vqf``: ``vqf.VQF(Ts).updateBatch(gyr, acc)`` (6D, online); rad/s and m/s^2; mean rate.
- ``offline_vqf``: ``vqf.offlineVQF(gyr, acc, None, Ts)`` (6D, acausal); rad/s and m/s^2; mean rate.
- ``madgwick``: ``ahrs.filters.Madgwick().updateIMU(q, gyr, acc, dt)``; rad/s and m/s^2; per-sample dt.
- ``mahony``: ``ahrs.filters.Mahony().updateIMU(q, gyr, acc, dt)``; rad/s and m/s^2; per-sample dt.
- ``imufusion``: ``Ahrs().update_no_magnetometer(gyr, acc)`` after ``set_sample_period(dt)``; deg/s, g.

All filters run with their documented default parameters (VQF's ``VQFParams`` defaults; ahrs Madgwick
gain 0.033, Mahony k_P = 1, k_I = 0.3; Fusion's ``FusionAhrsInitialise`` defaults: NWU, gain 0.5, with
its 3 s start-up gain ramp). VQF needs a constant sampling time: it gets the mean rate of ``t_s``.

Conventions, verified on synthetic data in ``tests/test_peers.py``: every peer already returns wxyz
quaternions that map body coordinates to a z-up world frame (VQF's ``quat6D`` is q_E_S with E z-up;
ahrs' IMU update uses the reference gravity [0, 0, 1]; imufusion's NWU is z-up), so no axis or order
change is needed beyond a sign canonicalisation.

Initial orientation: our solvers start at q0 = identity on the first sample; the peers find their
initial tilt from the accelerometer (ahrs and VQF from the first sample; imufusion converges from identity
during its 3 s start-up ramp, e.g. 2.9° -> 20° -> 30° after 1, 11, 101 samples of a +30° roll, and holds its
heading at zero meanwhile) and keep their own heading. Scores that remove a heading
offset (``rms_heading_aligned_deg``) are unaffected; pass ``q0`` to rotate a peer's output about world z
so that its first sample has q0's heading (the tilt always stays the peer's own).

Gyro timing: our motion model integrates the rate sample ω_t over [t_t, t_{t+1}] (q_{t+1} = q_t ⊗
exp(ω_t Δt_t)); the peers integrate the sample they are given over the interval that ends at it. With
``gyro_timing="forward"`` (default) each peer is handed ω_{t-1} together with a_t, so its gyro
integration is sample-for-sample the one our solvers use and every method is scored on the same clock.
``gyro_timing="native"`` feeds ω_t with a_t, as the packages' examples do (their estimate then runs one
sample ahead of ours). Which one matches a data set's truth clock is a property of the sensor: on BROAD
(truth on the IMU clock, 286 Hz) "native" is better (offlineVQF on the fast-rotation trial 06: 0.84° vs
1.82° heading-aligned RMS), while on ECE276A the learned VICON clock offset is fitted with the forward hold,
so "forward" is the consistent choice there; :mod:`orientrack.bench` uses exactly that.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from types import ModuleType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack import quat
from orientrack.conventions import G_M_S2
from orientrack.data import ImuSamples
from orientrack.errors import OrientrackError

Array = NDArray[np.float64]

PEERS: tuple[str, ...] = ("vqf", "offline_vqf", "madgwick", "mahony", "imufusion")
"""Names accepted by :func:`run_peer`."""

GYRO_TIMINGS: tuple[str, ...] = ("forward", "native")

_PACKAGE = {
    "vqf": "vqf",
    "offline_vqf": "vqf",
    "madgwick": "ahrs",
    "mahony": "ahrs",
    "imufusion": "imufusion",
}


def _import(module: str, peer: str) -> ModuleType:
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise OrientrackError(
            f"peer {peer!r} needs the package {_PACKAGE[peer]!r} (install orientrack[bench]), "
            f"got ImportError: {exc}"
        ) from exc


def peer_available(name: str) -> bool:
    """Whether the package behind peer ``name`` can be imported.

    Args:
        name: one of :data:`PEERS`.
    Returns:
        True if the peer can run here.
    """
    if name not in PEERS:
        raise OrientrackError(f"expected a peer name in {PEERS}, got {name!r}")
    try:
        importlib.import_module(_PACKAGE[name])
    except ImportError:
        return False
    return True


def _check_imu(imu: ImuSamples) -> tuple[Array, Array, Array]:
    t_s = np.asarray(imu.t_s, dtype=float)
    omega = np.asarray(imu.omega_body_rad_s, dtype=float)
    acc = np.asarray(imu.acc_body_g, dtype=float)
    n = t_s.shape[0] if t_s.ndim == 1 else -1
    if t_s.ndim != 1 or n < 2 or omega.shape != (n, 3) or acc.shape != (n, 3):
        raise OrientrackError(
            "expected ImuSamples with t_s (N,), omega_body_rad_s (N, 3), acc_body_g (N, 3) and N >= 2, "
            f"got t_s {t_s.shape}, omega {omega.shape}, acc {acc.shape}"
        )
    dt = np.diff(t_s)
    if not np.all(dt > 0):
        bad = int(np.argmax(~(dt > 0)))
        raise OrientrackError(f"expected strictly increasing t_s, got t_s[{bad + 1}] <= t_s[{bad}]")
    if not (np.all(np.isfinite(omega)) and np.all(np.isfinite(acc))):
        raise OrientrackError("expected finite gyro and accelerometer samples, got NaN or Inf")
    return t_s, omega, acc


def _timed_gyro(omega: Array, timing: str) -> Array:
    """The gyro sample handed to the peer together with acc sample t (see the module docstring)."""
    if timing == "native":
        return omega
    shifted = np.empty_like(omega)
    shifted[0] = 0.0  # no rate is known before sample 0; ahrs skips it, VQF and Fusion start from it
    shifted[1:] = omega[:-1]
    return shifted


def _run_vqf(t_s: Array, gyr: Array, acc_g: Array) -> Array:
    vqf = _import("vqf", "vqf")
    ts = float((t_s[-1] - t_s[0]) / (t_s.size - 1))
    filt = vqf.VQF(ts)
    out = filt.updateBatch(np.ascontiguousarray(gyr), np.ascontiguousarray(acc_g * G_M_S2))
    return np.asarray(out["quat6D"], dtype=float)


def _run_offline_vqf(t_s: Array, gyr: Array, acc_g: Array) -> Array:
    vqf = _import("vqf", "offline_vqf")
    ts = float((t_s[-1] - t_s[0]) / (t_s.size - 1))
    out = vqf.offlineVQF(np.ascontiguousarray(gyr), np.ascontiguousarray(acc_g * G_M_S2), None, ts)
    return np.asarray(out["quat6D"], dtype=float)


def _run_ahrs(cls_name: str, t_s: Array, gyr: Array, acc_g: Array) -> Array:
    _import("ahrs", cls_name.lower())
    filters = importlib.import_module("ahrs.filters")
    orientation = importlib.import_module("ahrs.common.orientation")
    filt = getattr(filters, cls_name)()  # documented defaults; no data -> nothing computed yet
    acc = acc_g * G_M_S2
    dt = np.diff(t_s)
    q = np.empty((t_s.size, 4))
    # Same start as the packages' own batch mode (_compute_all): tilt from the first accelerometer sample.
    q[0] = orientation.acc2q(acc[0].copy())
    for k in range(1, t_s.size):
        q[k] = filt.updateIMU(q[k - 1], gyr[k], acc[k], dt=float(dt[k - 1]))
    return q


def _run_madgwick(t_s: Array, gyr: Array, acc_g: Array) -> Array:
    return _run_ahrs("Madgwick", t_s, gyr, acc_g)


def _run_mahony(t_s: Array, gyr: Array, acc_g: Array) -> Array:
    return _run_ahrs("Mahony", t_s, gyr, acc_g)


def _run_imufusion(t_s: Array, gyr: Array, acc_g: Array) -> Array:
    imufusion = _import("imufusion", "imufusion")
    ahrs = imufusion.Ahrs()  # FusionAhrsInitialise defaults (NWU, gain 0.5, start-up ramp)
    gyr_dps = np.rad2deg(gyr)
    dt = np.diff(t_s, prepend=t_s[0] - (t_s[-1] - t_s[0]) / (t_s.size - 1))
    q = np.empty((t_s.size, 4))
    for k in range(t_s.size):
        ahrs.set_sample_period(float(dt[k]))
        ahrs.update_no_magnetometer(gyr_dps[k], acc_g[k])
        q[k] = ahrs.get_quaternion()
    return q


_RUNNERS: dict[str, Callable[[Array, Array, Array], Array]] = {
    "vqf": _run_vqf,
    "offline_vqf": _run_offline_vqf,
    "madgwick": _run_madgwick,
    "mahony": _run_mahony,
    "imufusion": _run_imufusion,
}


def heading_rad(q_world_body: ArrayLike) -> Array:
    """Heading of the body x axis about world z (yaw of the z-y'-x'' Euler angles).

    Args:
        q_world_body: (..., 4) wxyz.
    Returns:
        (...,) rad in (-π, π].
    """
    R = quat.to_matrix(q_world_body)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def run_peer(
    name: str,
    imu: ImuSamples,
    q0: ArrayLike | None = None,
    *,
    gyro_timing: str = "forward",
) -> Array:
    """Run one peer filter on calibrated samples.

    Args:
        name: one of :data:`PEERS`.
        imu: calibrated samples, t_s (N,) s, omega_body_rad_s (N, 3) rad/s, acc_body_g (N, 3) g.
        q0: optional (4,) wxyz q_world_body; the output is rotated about world z so that its first sample
            has q0's heading (yaw of the z-y'-x'' angles; the peers estimate tilt themselves).
        gyro_timing: "forward" (ω_t integrated over [t_t, t_{t+1}], as our solvers do) or "native".
    Returns:
        (N, 4) wxyz q_world_body, world z up, w >= 0.
    Raises:
        OrientrackError: unknown peer, missing package, bad samples, or a peer returning non-finite output.
    """
    if name not in PEERS:
        raise OrientrackError(f"expected a peer name in {PEERS}, got {name!r}")
    if gyro_timing not in GYRO_TIMINGS:
        raise OrientrackError(f"expected gyro_timing in {GYRO_TIMINGS}, got {gyro_timing!r}")
    t_s, omega, acc = _check_imu(imu)
    q = _RUNNERS[name](t_s, _timed_gyro(omega, gyro_timing), acc)
    if q.shape != (t_s.size, 4) or not np.all(np.isfinite(q)):
        raise OrientrackError(
            f"peer {name!r} returned {q.shape} with non-finite values for {t_s.size} samples"
        )
    q = quat.normalize(q)
    if q0 is not None:
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (4,) or not np.all(np.isfinite(q0)) or np.linalg.norm(q0) == 0:
            raise OrientrackError(f"expected q0 as a finite nonzero (4,) wxyz quaternion, got {q0!r}")
        psi = float(heading_rad(quat.normalize(q0)) - heading_rad(q[0]))
        q = quat.multiply(np.array([np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2)]), q)
    return quat.canonical(q)
