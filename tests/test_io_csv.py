"""Calibrated IMU logs and reference orientations as CSV (orientrack.io.imu_csv)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from orientrack import quat
from orientrack.conventions import G_M_S2
from orientrack.data import ImuSamples
from orientrack.errors import OrientrackError
from orientrack.io import DataWarning, format_imu_csv, format_trajectory_csv, load_imu_csv, load_truth_csv

HEADER = "t_s,gx_rad_s,gy_rad_s,gz_rad_s,ax_g,ay_g,az_g"


def _samples(n: int = 50, seed: int = 0) -> ImuSamples:
    rng = np.random.default_rng(seed)
    t = 100.0 + np.cumsum(rng.uniform(0.009, 0.011, n))
    return ImuSamples(t, rng.normal(0, 2, (n, 3)), rng.normal(0, 0.3, (n, 3)) + [0, 0, 1], "test")


def test_imu_csv_round_trip(tmp_path):
    imu = _samples()
    path = tmp_path / "imu.csv"
    path.write_text(format_imu_csv(imu))
    back = load_imu_csv(path)
    np.testing.assert_allclose(back.t_s, imu.t_s, atol=5e-7)
    np.testing.assert_allclose(back.omega_body_rad_s, imu.omega_body_rad_s, atol=5e-10)
    np.testing.assert_allclose(back.acc_body_g, imu.acc_body_g, atol=5e-10)
    assert back.source == str(path)


def test_imu_csv_units_column_order_and_extra_columns(tmp_path):
    """deg/s and m/s^2 columns, in another order, with a magnetometer column: the same samples, and a warning
    that names the ignored column."""
    imu = _samples()
    deg, ms2 = np.degrees(imu.omega_body_rad_s).tolist(), (imu.acc_body_g * G_M_S2).tolist()
    t = imu.t_s.tolist()
    rows = [
        f"{ms2[i][2]!r},{deg[i][0]!r},{t[i]!r},{ms2[i][0]!r},{deg[i][1]!r},7.5,{ms2[i][1]!r},{deg[i][2]!r}"
        for i in range(len(imu.t_s))
    ]
    path = tmp_path / "imu.csv"
    path.write_text("az_m_s2,gx_deg_s,t_s,ax_m_s2,gy_deg_s,mx_uT,ay_m_s2,gz_deg_s\n" + "\n".join(rows) + "\n")
    with pytest.warns(DataWarning, match="ignored column.*mx_uT"):
        back = load_imu_csv(path)
    np.testing.assert_allclose(back.t_s, imu.t_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.omega_body_rad_s, imu.omega_body_rad_s, rtol=1e-12)
    np.testing.assert_allclose(back.acc_body_g, imu.acc_body_g, rtol=1e-12)


def test_imu_csv_repeated_time_drops_the_later_row(tmp_path):
    text = f"{HEADER}\n0,0,0,0,0,0,1\n0.01,1,0,0,0,0,1\n0.01,2,0,0,0,0,1\n0.02,3,0,0,0,0,1\n"
    path = tmp_path / "imu.csv"
    path.write_text(text)
    with pytest.warns(DataWarning, match="repeated"):
        back = load_imu_csv(path)
    np.testing.assert_array_equal(back.omega_body_rad_s[:, 0], [0, 1, 3])


@pytest.mark.parametrize("missing", ["", "nan"])
def test_a_log_with_one_sensor_per_row_is_read_as_the_gyro_with_the_specific_force_interpolated(
    tmp_path, missing
):
    """A logger that writes each sensor's events as they come: gyro rows at 200 Hz and accelerometer rows at 100 Hz
    on their own clock (2.5 ms later), the other sensor's cells empty (or nan). The gyro's samples are read as they
    are, the specific force interpolated to their times (smooth motion: within 1e-3 g); gyro rows outside the
    accelerometer's span (the first and the last) are dropped. A row with part of a sensor's triple missing is
    refused as before."""
    t_g = np.arange(0.0, 2.0, 0.005)
    t_a = np.arange(0.0025, 2.0, 0.01)

    def acc(t: np.ndarray) -> np.ndarray:
        return np.stack([0.1 * np.sin(t), 0.2 * np.cos(2 * t), 1.0 + 0.05 * np.sin(3 * t)], axis=1)

    gyro = np.stack([np.sin(5 * t_g), np.cos(3 * t_g), 0.1 * t_g], axis=1)
    blank = ",".join([missing] * 3)
    rows = [
        (t, f"{t!r},{','.join(map(repr, g))},{blank}")
        for t, g in zip(t_g.tolist(), gyro.tolist(), strict=True)
    ]
    rows += [
        (t, f"{t!r},{blank},{','.join(map(repr, a))}")
        for t, a in zip(t_a.tolist(), acc(t_a).tolist(), strict=True)
    ]
    path = tmp_path / "async.csv"
    path.write_text(HEADER + "\n" + "\n".join(r for _, r in sorted(rows)) + "\n")
    with pytest.warns(
        DataWarning, match=r"one sensor each \(400 gyro, 200 accelerometer samples\).*2 gyro samples outside"
    ):
        imu = load_imu_csv(path)
    np.testing.assert_array_equal(imu.t_s, t_g[1:-1])
    np.testing.assert_array_equal(imu.omega_body_rad_s, gyro[1:-1])
    np.testing.assert_allclose(imu.acc_body_g, acc(t_g[1:-1]), atol=1e-3)
    path.write_text(f"{HEADER}\n0,1,2,3,{missing},{missing},{missing}\n0.1,1,{missing},3,4,5,6\n")
    with pytest.raises(OrientrackError, match="nan or inf"):
        load_imu_csv(path)
    # The same samples as two files, one per sensor (EuRoC-style names in the accelerometer's): the same log.
    gyro_file, acc_file = tmp_path / "gyro.csv", tmp_path / "acc.csv"
    gyro_file.write_text(
        "t_s,gx_rad_s,gy_rad_s,gz_rad_s\n"
        + "\n".join(",".join(map(repr, [t, *g])) for t, g in zip(t_g.tolist(), gyro.tolist(), strict=True))
    )
    acc_rows = (
        ",".join(map(repr, [1e9 * t, *(G_M_S2 * np.array(a)).tolist()]))
        for t, a in zip(t_a.tolist(), acc(t_a).tolist(), strict=True)
    )
    acc_file.write_text(
        "#timestamp [ns],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n" + "\n".join(acc_rows)
    )
    with pytest.warns(DataWarning, match="two files .400 gyro, 200 accelerometer samples"):
        two = load_imu_csv(gyro_file, acc_path=acc_file)
    np.testing.assert_array_equal(two.omega_body_rad_s, imu.omega_body_rad_s)
    np.testing.assert_allclose(two.t_s, imu.t_s, atol=1e-6)
    np.testing.assert_allclose(two.acc_body_g, imu.acc_body_g, atol=1e-6)


@pytest.mark.parametrize(
    "text,message",
    [
        ("", r"file is empty \(0 bytes\)"),
        (
            "gx_rad_s,gy_rad_s,gz_rad_s,ax_g,ay_g,az_g\n1,2,3,4,5,6\n1,2,3,4,5,6\n",
            "expected the time columns t_s or #timestamp",
        ),
        ("t_s,gx_rad_s,gy_rad_s,ax_g,ay_g,az_g\n0,1,2,4,5,6\n1,1,2,4,5,6\n", "missing gz_rad_s"),
        (
            "t_s,ax_g,ay_g,az_g\n0,1,2,3\n1,1,2,3\n",
            "expected the angular rate columns gx_rad_s, gy_rad_s, gz_rad_s or",
        ),
        (
            "t_s,gx_rad_s,gy_rad_s,gz_rad_s,gx_deg_s,gy_deg_s,gz_deg_s,ax_g,ay_g,az_g\n"
            + "0,1,2,3,4,5,6,7,8,9\n" * 2,
            "got several",
        ),
        (f"{HEADER}\n0,1,2,3,4,5,6\n1,1,2,x,4,5,6\n", "expected a number in every cell"),
        (f"{HEADER}\n0,1,2,3,4,5,6\n1,1,2,3,4,5\n", "expected a number in every cell"),
        (f"{HEADER}\n0,1,2,3,4,5,6\n1,1,nan,3,4,5,6\n2,1,2,3,4,5,6\n", r"nan or inf \(first: data row 2\)"),
        (f"{HEADER}\n0,1,2,3,4,5,6\n", "expected at least 2 IMU samples"),
        (f"{HEADER}\n0,1,2,3,4,5,6\n2,1,2,3,4,5,6\n1,1,2,3,4,5,6\n", "expected non-decreasing IMU times"),
        (f"{HEADER}\n", "expected at least 2 IMU samples"),
    ],
)
def test_imu_csv_refusals(tmp_path, text, message):
    path = tmp_path / "imu.csv"
    path.write_text(text)
    with pytest.raises(OrientrackError, match=message):
        load_imu_csv(path)


def test_imu_csv_refuses_a_file_over_the_size_cap_a_missing_file_and_a_directory(tmp_path):
    path = tmp_path / "imu.csv"
    path.write_text(format_imu_csv(_samples()))
    with pytest.raises(OrientrackError, match="more than the 100-byte cap"):
        load_imu_csv(path, max_bytes=100)
    with pytest.raises(OrientrackError, match=r"none\.csv: no such file"):
        load_imu_csv(tmp_path / "none.csv")
    with pytest.raises(OrientrackError, match="expected a file, got a directory"):
        load_truth_csv(tmp_path)
    path.write_bytes(b'"' + b"t" * 200_000 + b'"\n1\n')  # a header field over the csv module's limit
    with pytest.raises(OrientrackError, match="unreadable text"):
        load_imu_csv(path)
    path.write_bytes(b"t_s,\xff\xfe,x\n1,2,3\n")
    with pytest.raises(OrientrackError, match="unreadable text"):
        load_imu_csv(path)


def test_truth_csv_missing_frames_and_normalisation(tmp_path):
    rng = np.random.default_rng(1)
    q = quat.normalize(rng.normal(size=(6, 4)))
    t = np.arange(6) * 0.01
    scaled = q * np.array([1, 2, 0.5, 3, 1, 1])[:, None]  # not unit: normalised on load
    scaled[2] = np.nan  # lost tracking
    path = tmp_path / "truth.csv"
    path.write_text(format_trajectory_csv(t, np.nan_to_num(scaled, nan=0.0)).replace(
        f"{t[2]:.6f},0.000000000,0.000000000,0.000000000,0.000000000", f"{t[2]:.6f},nan,nan,nan,nan"
    ))  # fmt: skip
    truth = load_truth_csv(path)
    assert np.isnan(truth.R_world_body[2]).all()
    ok = [0, 1, 3, 4, 5]
    np.testing.assert_allclose(truth.R_world_body[ok], quat.to_matrix(q[ok]), atol=1e-8)
    np.testing.assert_allclose(truth.t_s, t)


def test_truth_csv_zero_and_partial_quaternions_become_missing_with_a_warning(tmp_path):
    path = tmp_path / "truth.csv"
    path.write_text("t_s,qw,qx,qy,qz\n0,1,0,0,0\n0.01,0,0,0,0\n0.02,1,nan,0,0\n0.03,1,0,0,0\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        truth = load_truth_csv(path)
    messages = " ".join(str(w.message) for w in caught if issubclass(w.category, DataWarning))
    assert "zero quaternion" in messages and "some NaN/Inf entries" in messages
    assert np.isnan(truth.R_world_body[1]).all() and np.isnan(truth.R_world_body[2]).all()
    np.testing.assert_allclose(truth.R_world_body[3], np.eye(3))


@pytest.mark.parametrize(
    "text,message",
    [
        (
            "t_s,w,x,y,z\n0,1,0,0,0\n1,1,0,0,0\n",
            "expected the quaternion columns qw, qx, qy, qz or q_RS_w",
        ),
        ("t_s,qw,qx,qy,qz\nnan,1,0,0,0\n1,1,0,0,0\n", "expected finite times"),
        ("t_s,qw,qx,qy,qz\n0,nan,nan,nan,nan\n1,nan,nan,nan,nan\n", "expected some valid reference frames"),
        ("t_s,qw,qx,qy,qz\n1,1,0,0,0\n0,1,0,0,0\n", "expected non-decreasing reference timestamps"),
    ],
)
def test_truth_csv_refusals(tmp_path, text, message):
    path = tmp_path / "truth.csv"
    path.write_text(text)
    with pytest.raises(OrientrackError, match=message):
        load_truth_csv(path)


def test_format_imu_csv_checks_shapes():
    with pytest.raises(OrientrackError, match="expected t_s"):
        format_imu_csv(ImuSamples(np.zeros(3), np.zeros((3, 2)), np.zeros((3, 3))))
    lines = format_imu_csv(_samples(3)).splitlines()
    assert lines[0] == HEADER and len(lines) == 4 and all(len(line.split(",")) == 7 for line in lines)


def test_euroc_layout_imu_and_ground_truth(tmp_path):
    """The EuRoC / TUM-VI files: ns time stamps, rad/s and m/s^2 under their own names, and a ground truth with
    spaces after the commas and position, velocity and bias columns (ignored, with a warning)."""
    imu = _samples()
    t_ns = np.round(imu.t_s * 1e9).astype(np.int64) + 1_403_636_579_000_000_000
    ms2 = imu.acc_body_g * G_M_S2
    lines = ["#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
             "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"]  # fmt: skip
    for k in range(len(t_ns)):
        values = [*imu.omega_body_rad_s[k].tolist(), *ms2[k].tolist()]
        lines.append(f"{t_ns[k]}," + ",".join(repr(v) for v in values))
    path = tmp_path / "data.csv"
    path.write_text("\n".join(lines) + "\n")
    back = load_imu_csv(path)
    np.testing.assert_allclose(back.t_s - back.t_s[0], (t_ns - t_ns[0]) * 1e-9, atol=1e-6)
    np.testing.assert_allclose(back.omega_body_rad_s, imu.omega_body_rad_s, rtol=1e-12)
    np.testing.assert_allclose(back.acc_body_g, imu.acc_body_g, rtol=1e-12)

    q = quat.normalize(np.random.default_rng(4).normal(size=(len(t_ns), 4)))
    gt = ["#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
          "v_RS_R_x [m s^-1]"]  # fmt: skip
    for k in range(len(t_ns)):
        gt.append(f"{t_ns[k]}, 1.0, 2.0, 3.0, " + ", ".join(repr(v) for v in q[k].tolist()) + ", 0.5")
    gt_path = tmp_path / "groundtruth.csv"
    gt_path.write_text("\n".join(gt) + "\n")
    with pytest.warns(
        DataWarning, match=r"ignored column\(s\) p_RS_R_x \[m\], p_RS_R_y \[m\], p_RS_R_z \[m\], v_RS"
    ):
        truth = load_truth_csv(gt_path)
    np.testing.assert_allclose(truth.t_s, back.t_s, atol=1e-6)
    np.testing.assert_allclose(truth.R_world_body, quat.to_matrix(q), atol=1e-12)


def test_truth_csv_columns_by_name_in_any_order(tmp_path):
    path = tmp_path / "truth.csv"
    path.write_text("qx,qy,qz,qw,t_s\n0,0,0,1,0\n0,0,1,0,0.5\n")
    truth = load_truth_csv(path)
    np.testing.assert_allclose(truth.t_s, [0, 0.5])
    np.testing.assert_allclose(truth.R_world_body[1], np.diag([-1.0, -1.0, 1.0]), atol=1e-12)  # 180° about z


@pytest.mark.parametrize(
    ("factor", "hint"), [(1.0, None), (1e3, "in ms"), (1e6, "in µs or ns"), (1 / 3600, "hours")]
)
def test_times_in_another_unit_than_seconds_are_flagged(tmp_path, factor, hint):
    """A 100 Hz log whose times are in ms, µs or hours but named t_s would integrate every rate over the wrong
    interval without a word: the loaders warn, naming the rate found and the likely unit; seconds give no warning."""
    t = np.arange(500) * 0.01
    imu = ImuSamples(t * factor, np.zeros((500, 3)), np.tile([0.0, 0.0, 1.0], (500, 1)))
    imu_csv, truth_csv = tmp_path / "imu.csv", tmp_path / "truth.csv"
    imu_csv.write_text(format_imu_csv(imu))
    truth_csv.write_text(format_trajectory_csv(t * factor, np.tile([1.0, 0.0, 0.0, 0.0], (500, 1))))
    for load in (load_imu_csv, load_truth_csv):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            load(imu_csv if load is load_imu_csv else truth_csv)
        messages = [
            str(w.message) for w in caught if issubclass(w.category, DataWarning) and "Hz" in str(w.message)
        ]
        if hint is None:
            assert messages == []
        else:
            assert len(messages) == 1 and hint in messages[0] and "expected times in s" in messages[0]


@pytest.mark.parametrize("sep", [";", "\t", "  "])
def test_semicolon_tab_and_blank_separated_logs_load_as_the_comma_ones(tmp_path, sep):
    """European spreadsheet and logger exports separate with semicolons or tabs, some tools with blanks: the
    header's separator is the file's, and the samples come out the same as from the comma-separated file."""
    t = 100.0 + np.arange(50) * 0.01
    rng = np.random.default_rng(9)
    imu = ImuSamples(
        t, rng.normal(0, 0.1, (50, 3)), np.tile([0.0, 0.0, 1.0], (50, 1)) + rng.normal(0, 0.01, (50, 3))
    )
    text = format_imu_csv(imu)
    comma, other = tmp_path / "comma.csv", tmp_path / "other.csv"
    comma.write_text(text)
    other.write_text(text.replace(",", sep))
    a, b = load_imu_csv(comma), load_imu_csv(other)
    for x, y in ((a.t_s, b.t_s), (a.omega_body_rad_s, b.omega_body_rad_s), (a.acc_body_g, b.acc_body_g)):
        np.testing.assert_array_equal(x, y)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (50, 1))
    truth = tmp_path / "truth.csv"
    truth.write_text(format_trajectory_csv(t, q).replace(",", sep))
    np.testing.assert_array_equal(load_truth_csv(truth).t_s, t)


def test_ros_rostopic_echo_and_px4_ulog2csv_exports(tmp_path):
    """The IMU as ROS 1 writes it (``rostopic echo -b bag -p /imu``: %time and the header stamp in ns, a frame id
    as text, the filter's orientation and covariances beside the rates and accelerations) and as PX4's ulog2csv
    writes sensor_combined (µs under a bare ``timestamp``): the same samples as orientrack's own CSV; a motion
    capture pose as ROS writes it (geometry_msgs/PoseStamped) is a reference."""
    imu = _samples()
    t_ns = np.round(imu.t_s * 1e9).astype(np.int64) + 1_700_000_000_000_000_000
    ms2 = imu.acc_body_g * G_M_S2
    cov = ",".join(f"field.orientation_covariance{i}" for i in range(9))
    head = (
        "%time,field.header.seq,field.header.stamp,field.header.frame_id,field.orientation.x,field.orientation.y,"
        f"field.orientation.z,field.orientation.w,{cov},field.angular_velocity.x,field.angular_velocity.y,"
        "field.angular_velocity.z,field.linear_acceleration.x,field.linear_acceleration.y,field.linear_acceleration.z"
    )
    lines = [head]
    for k in range(len(t_ns)):
        rates = ",".join(repr(v) for v in [*imu.omega_body_rad_s[k].tolist(), *ms2[k].tolist()])
        # the bag's recording time lags the message's stamp by a few ms: the stamp is the one read
        lines.append(
            f"{t_ns[k] + 3_000_000 + 17 * k},{k},{t_ns[k]},imu_link,0,0,0,1,{','.join(['0'] * 9)},{rates}"
        )
    ros = tmp_path / "imu_ros.csv"
    ros.write_text("\n".join(lines) + "\n")
    with pytest.warns(
        DataWarning, match=r"ignored column\(s\) %time, field.header.seq, field.header.frame_id"
    ):
        back = load_imu_csv(ros)
    np.testing.assert_allclose(back.t_s - back.t_s[0], (t_ns - t_ns[0]) * 1e-9, atol=1e-6)
    np.testing.assert_allclose(back.omega_body_rad_s, imu.omega_body_rad_s, rtol=1e-12)
    np.testing.assert_allclose(back.acc_body_g, imu.acc_body_g, rtol=1e-12)

    t_us = np.round(imu.t_s * 1e6).astype(np.int64) + 35_000_000
    px4 = ["timestamp,gyro_rad[0],gyro_rad[1],gyro_rad[2],gyro_integral_dt,accelerometer_timestamp_relative,"
           "accelerometer_m_s2[0],accelerometer_m_s2[1],accelerometer_m_s2[2],accelerometer_integral_dt"]  # fmt: skip
    for k in range(len(t_us)):
        g, a = imu.omega_body_rad_s[k].tolist(), ms2[k].tolist()
        px4.append(f"{t_us[k]},{g[0]!r},{g[1]!r},{g[2]!r},4000,0,{a[0]!r},{a[1]!r},{a[2]!r},4000")
    path = tmp_path / "log_sensor_combined_0.csv"
    path.write_text("\n".join(px4) + "\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        back = load_imu_csv(path)
    assert any("'timestamp' column in µs" in str(w.message) for w in caught)
    np.testing.assert_allclose(back.t_s - back.t_s[0], (t_us - t_us[0]) * 1e-6, atol=1e-9)
    np.testing.assert_allclose(back.omega_body_rad_s, imu.omega_body_rad_s, rtol=1e-12)

    q = quat.normalize(np.random.default_rng(5).normal(size=(len(t_ns), 4)))
    pose = ["%time,field.header.seq,field.header.stamp,field.header.frame_id,field.pose.position.x,"
            "field.pose.position.y,field.pose.position.z,field.pose.orientation.x,field.pose.orientation.y,"
            "field.pose.orientation.z,field.pose.orientation.w"]  # fmt: skip
    for k in range(len(t_ns)):
        x, y, z = (repr(v) for v in q[k, 1:].tolist())
        pose.append(f"{t_ns[k] + 5_000_000},{k},{t_ns[k]},world,0.1,0.2,0.3,{x},{y},{z},{float(q[k, 0])!r}")
    path = tmp_path / "vrpn_pose.csv"
    path.write_text("\n".join(pose) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        truth = load_truth_csv(path)
    np.testing.assert_allclose(truth.t_s, back.t_s - back.t_s[0] + t_ns[0] * 1e-9, atol=1e-6)
    np.testing.assert_allclose(truth.R_world_body, quat.to_matrix(q), atol=1e-12)


def test_a_bare_timestamp_column_takes_the_unit_of_a_usual_imu_rate(tmp_path):
    """200 Hz stamps in s, ms, µs or ns under ``timestamp``: each read in its unit; a missing column is still named."""
    t = np.arange(300) * 0.005
    for factor in (1.0, 1e3, 1e6, 1e9):
        lines = ["timestamp,gx_rad_s,gy_rad_s,gz_rad_s,ax_g,ay_g,az_g"]
        lines += [f"{v!r},0,0,0,0,0,1" for v in (t * factor + 7 * factor).tolist()]
        path = tmp_path / "imu.csv"
        path.write_text("\n".join(lines) + "\n")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DataWarning)
            np.testing.assert_allclose(load_imu_csv(path).t_s, t + 7, atol=1e-9)
    path.write_text("timestamp,field.angular_velocity.x,ax_g,ay_g,az_g\n0,0,0,0,1\n")
    with pytest.raises(OrientrackError, match="missing field.angular_velocity.y"):
        load_imu_csv(path)


def test_bare_timestamps_at_the_rates_logs_are_kept_at(tmp_path):
    """A reference's bare timestamp at 25 Hz or 10 Hz in µs (PX4 logs vehicle_attitude at 10-50 Hz) and an IMU's
    at 2 kHz in ns are read in their units (the 50 Hz-2 kHz guess read them as seconds); an accelerometer file at
    50 Hz, beside a 100 Hz gyro file, takes the gyro's unit (one clock), whatever its own rate."""
    for rate in (25.0, 10.0):
        t = 12.5 + np.arange(60) / rate
        lines = ["timestamp,q[0],q[1],q[2],q[3]"] + [f"{int(round(v * 1e6))},1,0,0,0" for v in t]
        path = tmp_path / f"att{rate:g}.csv"
        path.write_text("\n".join(lines) + "\n")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DataWarning)
            np.testing.assert_allclose(load_truth_csv(path).t_s, t, atol=1e-6)
    t = 3.0 + np.arange(400) / 2000.0
    path = tmp_path / "imu2k.csv"
    lines = ["timestamp,gx_rad_s,gy_rad_s,gz_rad_s,ax_g,ay_g,az_g"] + [
        f"{int(round(v * 1e9))},0,0,0,0,0,1" for v in t
    ]
    path.write_text("\n".join(lines) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        np.testing.assert_allclose(load_imu_csv(path).t_s, t, atol=1e-6)
    t_g, t_a = 5.0 + np.arange(300) / 100.0, 5.0 + np.arange(150) / 49.7
    gyro, acc = tmp_path / "gyro.csv", tmp_path / "acc.csv"
    gyro.write_text(
        "timestamp,gx_rad_s,gy_rad_s,gz_rad_s\n" + "".join(f"{int(v * 1e9)},0,0,0\n" for v in t_g)
    )
    acc.write_text("timestamp,ax_g,ay_g,az_g\n" + "".join(f"{int(v * 1e9)},0,0,1\n" for v in t_a))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        two = load_imu_csv(gyro, acc_path=acc)
    assert len(two.t_s) > 290 and abs(two.t_s[0] - 5.0) < 1e-6


def test_a_bare_timestamp_at_the_edge_of_its_band_takes_the_coarser_unit(tmp_path):
    """A reference at exactly 1 Hz and an IMU at exactly 10 Hz with bare timestamps in seconds: the step fits two
    units' bands at their edges, and the coarser one, seconds, is taken (it was read as ms: 60 s squeezed to 0.06)."""
    t = np.arange(60.0)
    path = tmp_path / "ref.csv"
    path.write_text("timestamp,qw,qx,qy,qz\n" + "".join(f"{v:.6f},1,0,0,0\n" for v in t))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        np.testing.assert_allclose(load_truth_csv(path).t_s, t)
    t = np.arange(100) * 0.1
    path = tmp_path / "imu.csv"
    path.write_text(
        "timestamp,gx_rad_s,gy_rad_s,gz_rad_s,ax_g,ay_g,az_g\n" + "".join(f"{v:.6f},0,0,0,0,0,1\n" for v in t)
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        np.testing.assert_allclose(load_imu_csv(path).t_s, t)
