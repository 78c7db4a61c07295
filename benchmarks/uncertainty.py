"""How well the GN solution's tilt σ (``track --uncertainty``) describes its actual tilt error on real data.

ECE276A train sets 1-9: each tracked as ``orientrack track --calibration`` tracks it, with a calibration fitted on
the other eight sets (leave-one-out, as the bench does; its own VICON enters only the score). BROAD: the 8
trials as distributed. For every recording: the RMS tilt error and the RMS σ_tilt over the scored samples, their
ratio (1 when the errors follow the solver's noise model; larger: the model is too confident), the fraction of
samples whose error is within 2σ (98.2 % under the model), and, on the ECE sets with gyro lock-ups, the same RMS
figures inside the lock-ups. Heading σ (until the first lock-up, where it stops being observable) against the
heading-aligned error's scale is printed for reference only: the scores remove a heading offset, the σ is of the
heading relative to the first sample.

Usage: python benchmarks/uncertainty.py [--sets 1,...,9] [--no-broad]   (about 2 min)
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
from _data import DATA, broad_trials

from orientrack import calibration_fit, evaluate, io, pipeline, quat, trajectory
from orientrack.bench.run import find_ece_sets
from orientrack.dropouts import detect_gyro_dropouts
from orientrack.trajectory import SolverOptions


def _row(name: str, out: pipeline.TrackOutputs) -> tuple[str, float]:
    m = out.metrics["gn"]["uncertainty"]
    truth = out.truth_at_samples
    assert truth is not None and out.sigma_tilt_rad is not None
    ok = truth.valid
    err = evaluate.tilt_error(quat.to_matrix(out.results["gn"].q_world_body[ok]), truth.R_world_true[ok])
    sig = out.sigma_tilt_rad[ok]
    line = (
        f"{name:50s} {np.degrees(np.sqrt(np.mean(err**2))):7.3f} {np.degrees(np.sqrt(np.mean(sig**2))):7.3f} "
        f"{m['tilt_error_over_sigma']:6.2f} {100 * m['tilt_within_2_sigma']:6.1f}"
    )
    head = m["heading_sigma_deg"]
    line += f" {head:8.2f}" if head is not None else f" {'':8s}"
    if out.dropout_intervals:
        inside = np.zeros(len(ok), bool)
        for a, b in out.dropout_intervals:
            inside[a:b] = True
        sel = inside[ok]
        line += (
            f"   lock-ups: error {np.degrees(np.sqrt(np.mean(err[sel] ** 2))):.2f}, "
            f"sigma {np.degrees(np.sqrt(np.mean(sig[sel] ** 2))):.2f}; "
            f"outside: sigma {np.degrees(np.sqrt(np.mean(sig[~sel] ** 2))):.2f}"
        )
    return line, float(m["tilt_error_over_sigma"])


def _covariance_seconds(out: pipeline.TrackOutputs) -> tuple[int, float]:
    """(samples, wall seconds) of the covariance alone: the solve with ``covariance`` minus the one without, each
    the best of three, on the run's own samples and options."""
    options = replace(SolverOptions(**out.metrics["solver_options"]), covariance=False)

    def best(opts: SolverOptions) -> float:
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            trajectory.solve(out.imu, solver="gn", options=opts)
            times.append(time.perf_counter() - t0)
        return min(times)

    return len(out.imu.t_s), best(replace(options, covariance=True)) - best(options)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", default="1,2,3,4,5,6,7,8,9")
    ap.add_argument("--no-broad", action="store_true")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    wanted = [int(x) for x in args.sets.split(",") if x]
    sets = {n: (imu, vicon) for n, imu, vicon in find_ece_sets(DATA)}
    loaded = {n: (io.load_imu(imu), io.load_vicon(vicon)) for n, (imu, vicon) in sets.items()}
    print(
        f"{'recording':50s} {'tilt':>7s} {'sigma':>7s} {'ratio':>6s} {'<=2sig':>6s} {'head sd':>8s}\n"
        f"{'':50s} {'rms deg':>7s} {'rms deg':>7s} {'':6s} {'%':>6s} {'deg':>8s}"
    )
    ratios: dict[str, list[float]] = {"ece276a": [], "broad": []}
    extra_s: list[tuple[int, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in wanted:
            others = [m for m in sorted(loaded) if m != n]
            recs = [loaded[m] for m in others]
            learned = calibration_fit.fit_calibration(recs, [detect_gyro_dropouts(raw) for raw, _ in recs])
            cal_path = Path(tmp) / f"loo{n}.json"
            calibration_fit.save_calibration(cal_path, learned)
            config = pipeline.TrackConfig(calibration_path=cal_path, uncertainty=True)
            out = pipeline.track(sets[n][0], sets[n][1], config=config)
            line, ratio = _row(f"ECE276A set {n} (calibrated on {len(others)} others)", out)
            ratios["ece276a"].append(ratio)
            print(line, flush=True)
    if not args.no_broad:
        for path in broad_trials():
            out = pipeline.track(path, config=pipeline.TrackConfig(uncertainty=True))
            line, ratio = _row(f"BROAD {path.stem}", out)
            extra_s.append(_covariance_seconds(out))
            ratios["broad"].append(ratio)
            print(line, flush=True)
    if extra_s:
        print(
            f"covariance on BROAD (the preset: random-walk bias and velocity states; "
            f"{min(n for n, _ in extra_s)}-{max(n for n, _ in extra_s)} samples): "
            f"{min(t for _, t in extra_s):.2f}-{max(t for _, t in extra_s):.2f} s beyond the solve"
        )
    for name, r in ratios.items():
        if r:
            print(f"{name}: tilt error / sigma median {np.median(r):.2f}, range {min(r):.2f}-{max(r):.2f}")


if __name__ == "__main__":
    main()
