"""Data loading for the solver benchmarks: ECE276A raw pickles (datasheet calibration) and BROAD trials.

Self-contained on purpose (plain pickle / scipy.io.loadmat and the datasheet formula), so the benchmark keeps
working while the io and calibration modules evolve.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import scipy.io

from orientrack.conventions import G_M_S2
from orientrack.data import ImuSamples

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("ORIENTRACK_DATA", REPO.parent / "shared" / "data"))

_VREF = 3.3
_ADC = 1023.0
_ACC_V_PER_G = 0.300
_GYRO_V_PER_DPS = 3.33e-3


def ece276a_imu(n: int, static_s: float = 1.0, acc_v_per_g: float = _ACC_V_PER_G) -> ImuSamples:
    """ECE276A train set n, calibrated with the datasheet formula; biases from the first static_s seconds.

    acc_v_per_g: accelerometer sensitivity (0.300 V/g datasheet typical; about 0.335 fits VICON).
    """
    with open(DATA / "ece276a" / "trainset" / "imu" / f"imuRaw{n}.p", "rb") as f:
        raw = np.asarray(pickle.load(f), dtype=float)
    t = raw[0]
    acc_c, gyro_c = raw[1:4].T, raw[4:7].T
    static = t - t[0] < static_s
    acc_scale = _VREF / _ADC / acc_v_per_g
    gyro_scale = np.deg2rad(_VREF / _ADC / _GYRO_V_PER_DPS)
    acc_bias = acc_c[static].mean(axis=0) - np.array([0.0, 0.0, 1.0]) / acc_scale
    gyro_bias = gyro_c[static].mean(axis=0)
    acc = (acc_c - acc_bias) * acc_scale
    omega = (gyro_c - gyro_bias) * gyro_scale
    return ImuSamples(t_s=t - t[0], omega_body_rad_s=omega, acc_body_g=acc, source=f"imuRaw{n}.p")


def ece276a_vicon(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(t_s unix, R_world_body (M, 3, 3)) of VICON set n."""
    with open(DATA / "ece276a" / "trainset" / "vicon" / f"viconRot{n}.p", "rb") as f:
        d = pickle.load(f, encoding="latin1")
    return np.asarray(d["ts"]).ravel(), np.moveaxis(np.asarray(d["rots"]), -1, 0)


def ece276a_t0(n: int) -> float:
    with open(DATA / "ece276a" / "trainset" / "imu" / f"imuRaw{n}.p", "rb") as f:
        return float(np.asarray(pickle.load(f))[0, 0])


def broad_trials() -> list[Path]:
    return sorted((DATA / "broad" / "data_mat").glob("*.mat"))


def broad_imu(path: Path) -> tuple[ImuSamples, np.ndarray]:
    """(samples, opt_quat (N, 4) wxyz with NaN rows) of one BROAD trial."""
    m = scipy.io.loadmat(path)
    rate = float(np.asarray(m["sampling_rate"]).ravel()[0])
    gyr = np.asarray(m["imu_gyr"], dtype=float)
    acc = np.asarray(m["imu_acc"], dtype=float) / G_M_S2
    t = np.arange(gyr.shape[0]) / rate
    return ImuSamples(t_s=t, omega_body_rad_s=gyr, acc_body_g=acc, source=path.name), np.asarray(
        m["opt_quat"]
    )
