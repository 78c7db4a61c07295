"""Tests of orientrack.units_check: a calibrated log's units checked against what its columns say."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import require_data

from orientrack import calibration, io, pipeline, synth, units_check
from orientrack.data import ImuSamples


@pytest.fixture(scope="module")
def log() -> ImuSamples:
    rec = synth.make_recording(synth.SynthConfig(duration_s=20.0, cam_rate_hz=0.0, seed=8))
    return calibration.apply_calibration(rec.raw, calibration.calibrate_datasheet(rec.raw))


def test_a_log_in_its_units_passes(log):
    assert units_check.acc_unit_warning(log) is None and units_check.gyro_unit_warning(log) is None
    errors = units_check.gyro_scale_errors_deg(log)
    assert errors["as given"] < 2.0 < errors["deg/s read as rad/s"] < errors["rad/s read as deg/s"]


@pytest.mark.parametrize(
    ("acc_factor", "gyro_factor", "acc_hint", "gyro_hint"),
    [
        (9.80665, 1.0, "m/s² read as g", None),
        (1 / 9.80665, 1.0, "g read as m/s²", None),
        (1.0, np.degrees(1.0), None, "deg/s read as rad/s"),
        (1.0, np.radians(1.0), None, "rad/s read as deg/s"),
    ],
)
def test_a_column_in_another_unit_is_named(log, acc_factor, gyro_factor, acc_hint, gyro_hint):
    """Specific force in m/s² under a g column (or the reverse), rates in deg/s under a rad/s column (or the
    reverse): the check names the likely mix-up, and only for the column concerned."""
    wrong = ImuSamples(log.t_s, log.omega_body_rad_s * gyro_factor, log.acc_body_g * acc_factor)
    acc, gyro = units_check.acc_unit_warning(wrong), units_check.gyro_unit_warning(wrong)
    assert (acc is None) == (acc_hint is None) and (acc_hint is None or acc_hint in acc)
    assert (gyro is None) == (gyro_hint is None) and (gyro_hint is None or gyro_hint in gyro)


def test_track_warns_about_a_csv_log_with_rates_in_deg_s(log, tmp_path):
    path = tmp_path / "imu.csv"
    path.write_text(io.format_imu_csv(ImuSamples(log.t_s, np.degrees(log.omega_body_rad_s), log.acc_body_g)))
    with pytest.warns(io.DataWarning, match="deg/s read as rad/s"):
        pipeline.load_recording(path, None, pipeline.TrackConfig())


@pytest.mark.parametrize("kind", ["ece276a", "broad"])
def test_the_real_logs_raise_no_unit_warning(kind):
    """The ECE276A train sets (learned calibration) and the BROAD trials: their units are right, and no check
    says otherwise (translations and taps included)."""
    from orientrack import calibration_fit

    if kind == "ece276a":
        learned = calibration_fit.load_calibration(calibration_fit.resolve_calibration_path("ece276a"))
        logs = []
        for n in range(1, 10):
            raw = io.load_imu(require_data(f"ece276a/trainset/imu/imuRaw{n}.p"))
            logs.append(
                calibration.apply_calibration(raw, calibration_fit.calibration_from_learned(learned, raw))
            )
    else:
        logs = [io.load_broad(p).imu for p in sorted(require_data("broad/data_mat").glob("*.mat"))]
        assert len(logs) == 8
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for imu in logs:
            assert units_check.acc_unit_warning(imu) is None and units_check.gyro_unit_warning(imu) is None


def test_rates_too_small_by_57_are_named_on_real_sets():
    """ECE276A sets 1-7 (learned calibration) with their rates divided by 57.3, as rad/s under deg/s columns
    give them: where the gravity direction turns the rates miss about all of the turn, a fifth to a third of it at
    57.3 times their value, and the check names "rad/s read as deg/s" (the median miss over every window, which
    rests and slow turns dominate, caught set 7 only). Sets 8 and 9 are not caught: their 0.2 s turns of the
    gravity direction are mostly the accelerometer's linear acceleration, which even the right rates miss."""
    from orientrack import calibration_fit

    learned = calibration_fit.load_calibration(calibration_fit.resolve_calibration_path("ece276a"))
    for n in range(1, 8):
        raw = io.load_imu(require_data(f"ece276a/trainset/imu/imuRaw{n}.p"))
        imu = calibration.apply_calibration(raw, calibration_fit.calibration_from_learned(learned, raw))
        small = ImuSamples(imu.t_s, np.radians(imu.omega_body_rad_s), imu.acc_body_g)
        relative = units_check.gyro_turn_relative_misses(small)
        assert relative["as given"] > 0.9 and relative["rad/s read as deg/s"] < 0.4, (n, relative)
        warning = units_check.gyro_unit_warning(small)
        assert warning is not None and "rad/s read as deg/s" in warning, n


def test_times_in_ms_get_their_own_warning_and_no_gyro_unit_hint(log, tmp_path):
    """Times in ms under t_s make every integrated rate 1000 times too large: the loader's warning names the
    times; the gyro check, which would blame the rates' unit, stays silent."""
    path = tmp_path / "ms.csv"
    path.write_text(io.format_imu_csv(ImuSamples(log.t_s * 1000.0, log.omega_body_rad_s, log.acc_body_g)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pipeline.load_recording(path, None, pipeline.TrackConfig())
    messages = [str(w.message) for w in caught if issubclass(w.category, io.DataWarning)]
    assert any("in ms (t_s 1000x too large)" in m for m in messages)
    assert not any("read as" in m for m in messages), messages
