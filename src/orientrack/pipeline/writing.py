"""A track run's outputs on disk: the output directory, the JSON, CSV and figure files (:func:`write_track_outputs`)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from orientrack import evaluate, io, quat
from orientrack.errors import OrientrackError
from orientrack.pipeline.config import TrackOutputs
from orientrack.pipeline.uncertainty import format_uncertainty_csv


def _json(obj: Any) -> str:
    def default(o: Any) -> Any:
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, Path):
            return str(o)
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    def clean(o: Any) -> Any:  # JSON has no NaN: write null
        if isinstance(o, float) and not math.isfinite(o):
            return None
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [clean(v) for v in o]
        return o

    return json.dumps(clean(json.loads(json.dumps(obj, default=default))), indent=2) + "\n"


def _refuse_file_in_the_way(out_dir: Path) -> None:
    """Refuse an output directory whose nearest existing ancestor (or itself) is a file."""
    ancestor = next((a for a in (out_dir, *out_dir.parents) if a.exists()), Path("."))
    if not ancestor.is_dir():
        raise OrientrackError(f"{out_dir}: expected a directory for the outputs, but {ancestor} is a file")


def check_out_dir(out_dir: Path) -> None:
    """Refuse, before any work, an output directory that cannot be made: one under a file, or one the file system
    will not create (it is made and removed again, so a run that then fails on its input leaves nothing).

    Raises:
        OrientrackError: naming the directory and why.
    """
    out_dir = Path(out_dir)
    _refuse_file_in_the_way(out_dir)
    if out_dir.exists():
        return
    missing = [d for d in (out_dir, *out_dir.parents) if not d.exists()]
    try:
        out_dir.mkdir(parents=True)
    except OSError as exc:
        raise OrientrackError(
            f"{out_dir}: cannot create the output directory ({exc.strerror or exc})"
        ) from None
    for d in missing:  # innermost first
        try:
            d.rmdir()
        except OSError:
            break


def prepare_out_dir(out_dir: Path, force: bool, expected: Sequence[str], create: bool = True) -> Path:
    """Create the output directory; refuse to overwrite earlier outputs without ``force``.

    Args:
        out_dir: directory to write into.
        force: allow overwriting files from an earlier run; with ``create``, the earlier run's files among
            ``expected`` are removed first, so none that this run does not write (a panorama, an error plot) is
            left beside its outputs.
        expected: the file names a run of this kind may write.
        create: create the directory (False: only check, so a run that fails on its input leaves nothing).
    Returns:
        The directory path.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OrientrackError(f"{out_dir}: expected a directory for the outputs, got a file")
    if create:  # made below, with the same error if it cannot be
        _refuse_file_in_the_way(out_dir)
    else:
        check_out_dir(out_dir)
    clash = [name for name in expected if (out_dir / name).exists()]
    if clash and not force:
        raise OrientrackError(
            f"{out_dir}: holds outputs of an earlier run ({', '.join(clash)}); pass --force to overwrite"
        )
    if create:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
            for name in clash:
                (out_dir / name).unlink(missing_ok=True)
        except OSError as exc:
            raise OrientrackError(
                f"{out_dir}: cannot create the output directory ({exc.strerror or exc})"
            ) from None
    return out_dir


TRACK_FILES = (
    "calibration.json",
    "trajectory.csv",
    "trajectory_gyro.csv",
    "metrics.json",
    "rpy.png",
    "error.png",
    "cost.png",
    "panorama.png",
    "trajectory_refined.csv",
    "uncertainty.csv",
)


def write_track_outputs(outputs: TrackOutputs, out_dir: Path, force: bool = False) -> list[Path]:
    """Write calibration.json, trajectory.csv, trajectory_gyro.csv, metrics.json and the figures.

    Args:
        outputs: what :func:`track` returned.
        out_dir: output directory (created).
        force: overwrite an earlier run's files.
    Returns:
        The paths written, in order.
    """
    from orientrack import plots

    out_dir = prepare_out_dir(out_dir, force, TRACK_FILES)
    written: list[Path] = []

    def put_text(name: str, text: str) -> None:
        io.atomic_write_text(out_dir / name, text)
        written.append(out_dir / name)

    t = outputs.imu.t_s
    main = outputs.metrics["solver"]
    put_text("calibration.json", _json(outputs.calibration_summary))
    put_text("trajectory.csv", io.format_trajectory_csv(t, outputs.results[main].q_world_body))
    put_text("trajectory_gyro.csv", io.format_trajectory_csv(t, outputs.results["gyro"].q_world_body))
    if outputs.refined is not None:
        put_text("trajectory_refined.csv", io.format_trajectory_csv(t, outputs.refined))
    if outputs.sigma_tilt_rad is not None and outputs.sigma_heading_rad is not None:
        put_text(
            "uncertainty.csv", format_uncertainty_csv(t, outputs.sigma_tilt_rad, outputs.sigma_heading_rad)
        )
    put_text("metrics.json", _json(outputs.metrics))

    t_rel = t - t[0]
    drop_s = [tuple(x) for x in outputs.metrics["gyro_dropouts"] + outputs.metrics.get("imu_time_gaps", [])]
    estimates = {name: r.q_world_body for name, r in outputs.results.items()}
    if outputs.refined is not None:
        estimates["refined"] = outputs.refined
    truth_curve = None
    if outputs.truth_R_at_imu is not None:
        q_truth = np.full((len(t), 4), np.nan)
        ok = outputs.truth_valid
        q_truth[ok] = quat.from_matrix(outputs.truth_R_at_imu[ok])
        truth_curve = (t_rel, q_truth)
    plots.plot_rpy(
        out_dir / "rpy.png", t_rel, estimates, truth_curve, drop_s, title=Path(outputs.source).name
    )
    written.append(out_dir / "rpy.png")
    if outputs.truth_R_at_imu is not None:
        errs, tilts = {}, {}
        ok = outputs.truth_valid
        for name, r in outputs.results.items():
            R_est = quat.to_matrix(r.q_world_body)
            e = np.full(len(t), np.nan)
            ti = np.full(len(t), np.nan)
            e[ok] = evaluate.rotation_angle_error(R_est[ok], outputs.truth_R_at_imu[ok])
            ti[ok] = evaluate.tilt_error(R_est[ok], outputs.truth_R_at_imu[ok])
            errs[name], tilts[name] = e, ti
        faults = [(a, b) for a, b, _ in outputs.metrics.get("truth_check", {}).get("flagged", [])]
        plots.plot_errors(
            out_dir / "error.png",
            t_rel,
            errs,
            tilts,
            drop_s,
            title=Path(outputs.source).name,
            truth_faults_s=faults,
            tilt_sigma_rad=None if outputs.sigma_tilt_rad is None else ("gn", outputs.sigma_tilt_rad),
        )
        written.append(out_dir / "error.png")
    histories = {n: r.cost_history for n, r in outputs.results.items() if n != "gyro"}
    plots.plot_costs(out_dir / "cost.png", histories, title=Path(outputs.source).name)
    written.append(out_dir / "cost.png")
    if outputs.panorama is not None:
        io.atomic_save_png(out_dir / "panorama.png", outputs.panorama.image)
        written.append(out_dir / "panorama.png")
    return written
