"""The accuracy benchmark: table assembly without data, and a quick leave-one-out run on the real data."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import require_data

from orientrack import bench, calibration_fit
from orientrack.bench import COLUMNS, METHODS, BenchResult, run_bench
from orientrack.errors import OrientrackError

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _row(dataset: str, recording: str, method: str, value: float) -> dict:
    return {
        "dataset": dataset,
        "recording": recording,
        "method": method,
        "rms_deg": value,
        "rms_heading_aligned_deg": value / 2,
        "rms_segment_aligned_deg": math.nan if dataset == "broad" else value / 3,
        "tilt_rms_deg": value / 4,
        "seconds": 0.5,
    }


def test_summary_rows_are_mean_and_median_per_dataset_and_method() -> None:
    rows = [
        _row("ece276a", f"set{k}", m, v) for k, (m, v) in enumerate([("gn", 1.0), ("gn", 2.0), ("gn", 6.0)])
    ]
    rows += [_row("ece276a", f"set{k}", "vqf", 3.0) for k in range(3)]
    rows += [_row("broad", "01_x", "gn", 2.0), _row("broad", "02_y", "gn", 4.0)]
    out = bench.with_summaries(rows, ("gn", "vqf"))
    res = BenchResult(out, ("gn", "vqf"))
    assert res.lookup("ece276a:mean", "gn")["rms_deg"] == pytest.approx(3.0)
    assert res.lookup("ece276a:median", "gn")["rms_deg"] == pytest.approx(2.0)
    assert res.lookup("ece276a:median", "vqf")["tilt_rms_deg"] == pytest.approx(0.75)
    assert res.lookup("broad:mean", "gn")["rms_heading_aligned_deg"] == pytest.approx(1.5)
    assert math.isnan(res.lookup("broad:median", "gn")["rms_segment_aligned_deg"])
    assert len(res.per_recording()) == len(rows)
    with pytest.raises(OrientrackError, match="expected a row"):
        res.lookup("broad:mean", "vqf")


def test_markdown_and_csv_hold_every_number() -> None:
    rows = bench.with_summaries(
        [_row("ece276a", "set1", "gn", 1.234), _row("broad", "01_x", "gn", 2.5)], ("gn",)
    )
    res = BenchResult(rows, ("gn",), notes=["a note"])
    md = res.to_markdown()
    assert "### ece276a: rms_deg (deg)" in md and "### broad: tilt_rms_deg (deg)" in md
    assert "| set1 | 1.23 |" in md and "| **median** | 2.50 |" in md
    assert "### broad: rms_segment_aligned_deg" not in md  # all NaN for BROAD: no table
    assert "- a note" in md
    summary = res.summary_markdown()
    assert "| method | ece276a rms | ece276a rms_heading_aligned |" in summary
    assert "broad rms_segment_aligned" not in summary
    assert "| gn | 1.23 | 0.62 | 0.41 | 0.31 | 2.50 | 1.25 | 0.62 |" in summary
    with pytest.raises(OrientrackError, match="statistic"):
        res.summary_markdown("max")
    parsed = list(csv.DictReader(io.StringIO(res.to_csv())))
    assert tuple(parsed[0].keys()) == COLUMNS
    assert len(parsed) == len(rows)
    assert float(parsed[0]["rms_deg"]) == pytest.approx(1.234)
    broad = [p for p in parsed if p["dataset"] == "broad"]
    assert broad[0]["rms_segment_aligned_deg"] == ""


def test_bad_arguments_raise(tmp_path: Path) -> None:
    with pytest.raises(OrientrackError, match="expected methods"):
        run_bench(tmp_path, methods=["kalman"])
    with pytest.raises(OrientrackError, match="found neither"):
        run_bench(tmp_path, methods=["gn"])
    with pytest.raises(OrientrackError, match="variant names"):
        run_bench(tmp_path, methods=["gn"], variants={"vqf": None})
    with pytest.raises(OrientrackError, match="clock_offset"):
        run_bench(tmp_path, methods=["gn"], clock_offset="vicon")
    with pytest.raises(OrientrackError, match="peer timing"):
        run_bench(tmp_path, methods=["gn"], broad_peer_timing="late")
    with pytest.raises(OrientrackError, match="expected a method"):
        bench.run_method("kalman", None)  # type: ignore[arg-type]
    with pytest.raises(OrientrackError, match="broad_calibration"):
        run_bench(tmp_path, methods=["gn"], broad_calibration="all_trials")


def test_quick_run_on_real_data(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, data_dir: Path, require_data
) -> None:
    require_data("ece276a/trainset")  # skip, or fail with ORIENTRACK_REQUIRE_DATA=1, if missing
    require_data("broad/data_mat")
    from orientrack import calibration_fit

    # Spy on the calibration fit: the evaluated sets' recordings must never be among its inputs.
    seen: list[list[str]] = []
    real_fit = calibration_fit.fit_calibration

    def spy(recordings, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003
        seen.append([raw.source for raw, _ in recordings])
        return real_fit(recordings, *args, **kwargs)

    monkeypatch.setattr(calibration_fit, "fit_calibration", spy)
    res = run_bench(data_dir, tmp_path, quick=True)

    assert res.methods == ("gn", "offline_vqf")
    recs = [r for r in res.per_recording()]
    assert {(r["recording"], r["method"]) for r in recs} == {
        (rec, m) for rec in ("set1", "set3", res.per_recording()[-1]["recording"]) for m in res.methods
    }
    assert len(seen) == 1 and len(seen[0]) == 7
    assert not any(s.endswith(("imuRaw1.p", "imuRaw3.p")) for s in seen[0])
    for r in recs:
        for key in ("rms_deg", "rms_heading_aligned_deg", "tilt_rms_deg", "seconds"):
            assert math.isfinite(r[key]) and r[key] >= 0.0, (r, key)
        assert r["rms_heading_aligned_deg"] <= r["rms_deg"] + 1e-9
        assert r["tilt_rms_deg"] <= r["rms_heading_aligned_deg"] + 1e-9
        # first 15-25 s of real data: every method must track (a broken convention gives tens of degrees)
        assert r["rms_heading_aligned_deg"] < 8.0, r
    ece = [r for r in recs if r["dataset"] == "ece276a"]
    assert all(math.isfinite(r["rms_segment_aligned_deg"]) for r in ece)
    assert (tmp_path / "bench.md").read_text().startswith("### ece276a")
    parsed = list(csv.DictReader((tmp_path / "bench.csv").open()))
    assert len(parsed) == len(res.rows)
    assert np.isclose(float(parsed[0]["rms_deg"]), res.rows[0]["rms_deg"])


def test_broad_leave_one_out_calibration_rows(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, data_dir: Path
) -> None:
    """broad_calibration="leave_one_out": trial 04 as distributed and, as the dataset broad_loo_calibrated,
    corrected by a rate calibration fitted on the seven other trials only (a spy on the fit) and scored with its
    clock offset and body rotation. Its heading-aligned RMS falls from 3.92° to 0.63° for GN (measured; asserted:
    below a quarter, for offlineVQF too), tilt stays within 0.1° (0.40° -> 0.47°), the fit's figures are in extra;
    a data folder with one trial has nothing to fit on."""
    from orientrack import calibration_rates

    root = require_data("broad/data_mat")
    seen: list[int] = []
    real_fit = calibration_rates.fit_rate_calibration

    def spy(recordings, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003
        seen.append(len(recordings))
        return real_fit(recordings, *args, **kwargs)

    monkeypatch.setattr(calibration_rates, "fit_rate_calibration", spy)
    res = run_bench(
        data_dir,
        methods=["gn", "offline_vqf"],
        ece_sets=(),
        broad_trials=["04"],
        broad_calibration="leave_one_out",
    )
    assert seen == [7]
    fit = res.extra["broad_loo_calibrated"]["04_undisturbed_slow_rotation_with_breaks_A"]
    assert len(fit["trained_on"]) == 7 and not any(name.startswith("04") for name in fit["trained_on"])
    assert fit["clock_offset_s"] == pytest.approx(-0.0023, abs=5e-4)
    assert max(abs(x - 1.0) for x in fit["gyro_scale_factors"]) < 0.02
    for method in ("gn", "offline_vqf"):
        given = res.lookup("broad:04_undisturbed_slow_rotation_with_breaks_A", method)
        fixed = res.lookup("broad_loo_calibrated:04_undisturbed_slow_rotation_with_breaks_A", method)
        assert fixed["rms_heading_aligned_deg"] < 0.25 * given["rms_heading_aligned_deg"]
        assert fixed["tilt_rms_deg"] == pytest.approx(given["tilt_rms_deg"], abs=0.1)
        assert math.isnan(fixed["rms_segment_aligned_deg"])
    assert "### broad_loo_calibrated: rms_heading_aligned_deg" in res.to_markdown()
    one = tmp_path / "broad" / "data_mat"
    one.mkdir(parents=True)
    (one / "04.mat").symlink_to(next(root.glob("04_*.mat")))
    with pytest.raises(OrientrackError, match="expected another BROAD trial"):
        run_bench(tmp_path, methods=["gn"], broad_seconds=5.0, broad_calibration="leave_one_out")


def test_methods_cover_ours_and_every_peer() -> None:
    assert METHODS[:3] == ("gyro", "pgd", "gn")
    assert set(METHODS[3:]) == {"vqf", "offline_vqf", "madgwick", "mahony", "imufusion"}


def test_targets_are_checked_against_the_issue_thresholds() -> None:
    rows = [_row("ece276a", f"set{k}", "gn", 2.0) for k in range(1, 10)]  # rms 2, seg 0.67, tilt 0.5, head 1
    rows[2] = _row("ece276a", "set3", "gn", 4.4)  # heading-aligned 2.2 > 2.0, tilt 1.1 > 1.0
    rows += [_row("broad", "01_x", "gn", 2.0), _row("broad", "01_x", "offline_vqf", 3.0)]
    rows += [_row("broad", "02_y", "gn", 2.0), _row("broad", "02_y", "offline_vqf", 1.0)]
    res = BenchResult(bench.with_summaries(rows, ("gn", "offline_vqf")), ("gn", "offline_vqf"))
    checks = bench.check_targets(res)
    failed = {(c["target"], c["recording"]) for c in checks if not c["passed"]}
    assert failed == {
        ("tilt_rms_deg < 1.0", "set3"),
        ("rms_heading_aligned_deg < 2.0", "set3"),
        ("rms_heading_aligned_deg < offline_vqf", "02_y"),
        ("tilt_rms_deg < offline_vqf", "02_y"),
    }
    assert len(checks) == 1 + 9 + 9 + 3 + 4
    text = bench.format_targets(checks)
    assert "| tilt_rms_deg < 1.0 | set3 | 1.10 | 1.00 | NO |" in text
    assert f"{len(checks) - 4} of {len(checks)} targets met." in text


def test_truth_for_scoring_is_levelled_and_on_regular_stamps() -> None:
    from types import SimpleNamespace

    from orientrack import so3
    from orientrack.data import GroundTruth

    tilt = so3.exp(np.array([0.01, -0.004, 0.0]))  # the VICON world's up is tilt @ z
    learned = SimpleNamespace(up_vicon_world=tilt @ np.array([0.0, 0.0, 1.0]))
    R_level = calibration_fit.level_rotation(learned.up_vicon_world)
    np.testing.assert_allclose(R_level @ learned.up_vicon_world, [0.0, 0.0, 1.0], atol=1e-12)
    assert np.rad2deg(so3.angle(R_level)) == pytest.approx(
        np.rad2deg(np.linalg.norm([0.01, 0.004])), rel=1e-6
    )
    rng = np.random.default_rng(1)
    t = 100.0 + np.arange(200) * 0.01 + rng.normal(0.0, 0.003, 200)
    R = np.repeat(tilt[None], 200, axis=0)
    out = calibration_fit.truth_for_scoring(GroundTruth(np.sort(t), R), learned)
    np.testing.assert_allclose(np.diff(out.t_s), np.diff(out.t_s)[0], atol=1e-9)  # regular grid
    assert abs(np.median(out.t_s - np.sort(t))) < 1e-3
    np.testing.assert_allclose(out.R_world_body[:, :, 2] @ [0, 0, 1.0], 1.0, atol=1e-12)  # body z is up again


def test_variants_may_set_a_preset_field_and_presets_can_be_switched_off(
    monkeypatch: pytest.MonkeyPatch, data_dir: Path
) -> None:
    """A variant's own value of a field the BROAD preset sets reaches the solver (the preset fills only the
    fields it leaves at their defaults); with use_preset=False our solvers get the options as given, BROAD's
    gyro timing kept."""
    from orientrack import presets, trajectory

    require_data("broad/data_mat")
    used: list[trajectory.SolverOptions] = []
    real_solve = trajectory.solve

    def spy(imu, *args, options=None, **kwargs):  # noqa: ANN001, ANN002, ANN003
        used.append(options)
        return real_solve(imu, *args, options=options, **kwargs)

    monkeypatch.setattr(trajectory, "solve", spy)
    wide = trajectory.SolverOptions(velocity_prior_m_s=0.3)
    kw = dict(methods=["gn"], ece_sets=(), broad_trials=["04"], broad_seconds=3.0)
    res = run_bench(data_dir, variants={"gn_wide": wide}, **kw)
    broad = presets.SOLVER_PRESETS["broad"]
    assert [o.velocity_prior_m_s for o in used] == [broad["velocity_prior_m_s"], 0.3]
    assert all(o.bias_random_walk_rad_s2 == broad["bias_random_walk_rad_s2"] for o in used)
    assert res.methods == ("gn", "gn_wide")
    used.clear()
    bare = run_bench(data_dir, use_preset=False, **kw)
    assert used == [trajectory.SolverOptions(gyro_timing=broad["gyro_timing"])]
    assert any("without the input presets" in note for note in bare.notes)
