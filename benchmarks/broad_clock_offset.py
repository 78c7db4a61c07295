"""How BROAD's scores depend on the clock offset between the IMU and the optical truth, for GN and offlineVQF.

BROAD states its optical ground truth on the IMU clock, sample for sample, and ``orientrack bench`` scores it
that way (clock offset 0). This script scores the same two estimates (GN with the BROAD preset, offlineVQF with
its native timing, as the bench runs them) against the truth slerped at t + offset, for offsets in IMU samples,
and prints per offset the median heading-aligned and tilt RMS of each method and how many of the 16
trial/metric pairs GN wins; then, per trial, the offset that minimises each method's tilt RMS.

A score that falls when the truth is shifted says how much of it is timing, not estimation: the offset is the
same for every method, so it moves every method's score together.

Usage: python benchmarks/broad_clock_offset.py [--offsets -2,-1.5,-1,-0.75,-0.5,-0.25,0,0.5,1]
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
from _data import broad_trials

from orientrack import evaluate, io
from orientrack.bench import run_method
from orientrack.presets import preset_options

METHODS = ("gn", "offline_vqf")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--offsets", default="-2,-1.5,-1,-0.75,-0.5,-0.25,0,0.5,1", help="offsets in IMU samples")
    args = ap.parse_args()
    offsets = [float(x) for x in args.offsets.split(",")]
    files = broad_trials()
    if not files:
        raise SystemExit("no BROAD trials found (set ORIENTRACK_DATA)")
    options = preset_options(None, "broad")
    # scores[method][offset index, trial, (heading, tilt)]
    scores = {m: np.zeros((len(offsets), len(files), 2)) for m in METHODS}
    names = []
    for k, path in enumerate(files):
        trial = io.load_broad(path)
        names.append(path.stem[:2])
        dt = 1.0 / trial.rate_hz
        for method in METHODS:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                q, _, _ = run_method(method, trial.imu, None, options, "native")
            for i, off in enumerate(offsets):
                s = evaluate.score_trajectory(
                    trial.imu.t_s,
                    q,
                    trial.truth,
                    clock_offset_s=off * dt,
                    mask=trial.movement,
                    interpolate=True,
                )
                scores[method][i, k] = s.rms_heading_aligned_deg, s.tilt_rms_deg
    print(f"BROAD, {len(files)} trials: truth slerped at t + offset (offset in IMU samples of 3.5 ms)")
    print("offset  gn heading/tilt median  offline_vqf heading/tilt median  gn ahead (of 16)")
    for i, off in enumerate(offsets):
        g, v = scores["gn"][i], scores["offline_vqf"][i]
        ahead = int(np.sum(g < v))
        gm, vm = np.median(g, axis=0), np.median(v, axis=0)
        print(
            f"{off:6.2f}  {gm[0]:8.3f} {gm[1]:8.3f}           {vm[0]:8.3f} {vm[1]:8.3f}              {ahead:3d}"
        )
    print("\nper trial: tilt RMS at offset 0 -> at the best offset (best offset), each method")
    for k, name in enumerate(names):
        parts = []
        for method in METHODS:
            tilt = scores[method][:, k, 1]
            best = int(np.argmin(tilt))
            zero = offsets.index(0.0) if 0.0 in offsets else best
            parts.append(f"{method} {tilt[zero]:.3f} -> {tilt[best]:.3f} ({offsets[best]:+.2f})")
        print(f"  {name}: " + "   ".join(parts))


if __name__ == "__main__":
    main()
