"""Speed of the trajectory solvers: PGD-1000 vs Gauss-Newton, and GN's linear scaling in T.

Prints (all in one process, so the machine load is shared by both solvers):
  1. ECE276A set 1: PGD (1000 iterations) and GN (cost="original" and "full") times, final original costs,
     and the speed ratio.
  2. A BROAD trial (~57k samples): the same; then every BROAD trial with the default and the BROAD preset, with
     how far each answer is from a tight-tolerance solve (stop check) and the slowest trial of each.
  3. ECE276A train sets 1-9 with cost="original": GN's final original cost vs PGD-1000's.
  4. Scaling of GN (default "full" cost) on synthetic data, T = 1e3 .. 1e6.

The host's speed varies (CPU steal), so a fixed NumPy/LAPACK workload ("host probe", the same as the
session's probe script) is timed at the start and the end: compare runs through it.

Runs on one core by default: OMP_NUM_THREADS / OPENBLAS_NUM_THREADS / MKL_NUM_THREADS are set to 1 before
NumPy is imported (the targets are one-core figures, and on a 2-core machine BLAS threads only add overhead to
the small banded solves); ``--threads N`` uses N, ``--threads env`` leaves the environment as it is.

Usage: python benchmarks/solver_speed.py [--quick] [--skip-sets] [--max-t 1000000] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _set_threads(argv: list[str]) -> None:
    """Apply --threads before NumPy is imported (BLAS reads these variables once, at load time)."""
    value = "1"
    for i, arg in enumerate(argv):
        if arg == "--threads" and i + 1 < len(argv):
            value = argv[i + 1]
        elif arg.startswith("--threads="):
            value = arg.split("=", 1)[1]
    if value != "env":
        for var in _THREAD_VARS:
            os.environ[var] = value


if __name__ == "__main__":
    _set_threads(sys.argv)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _data import DATA, broad_imu, broad_trials, ece276a_imu  # noqa: E402

from orientrack import quat  # noqa: E402
from orientrack.data import ImuSamples  # noqa: E402
from orientrack.presets import preset_options  # noqa: E402
from orientrack.synth import body_rates  # noqa: E402
from orientrack.trajectory import SolveResult, SolverOptions, solve  # noqa: E402

PGD_1000 = SolverOptions(max_iterations=1000, tolerance=0.0)


def host_probe() -> str:
    """Seconds of a fixed NumPy/LAPACK workload (best of 5): lower means a faster host phase."""
    from scipy.linalg import solveh_banded

    rng = np.random.default_rng(0)
    T = 171_000
    a = rng.standard_normal((T, 3))
    b = rng.standard_normal((T, 3))
    ab = np.empty((6, T))
    ab[:] = 0.1
    ab[-1] = 10.0
    rhs = rng.standard_normal(T)
    img = rng.random((2048, 4096), dtype=np.float32)
    idx = rng.integers(0, img.size, 3_000_000)
    best = 1e9
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(10):
            c = np.cross(a, b)
            n = np.sqrt(np.einsum("ij,ij->i", c, c))
            a2 = a + (np.sin(n) / (n + 1e-9))[:, None] * c
        solveh_banded(ab, rhs, check_finite=False)
        solveh_banded(ab, rhs, check_finite=False)
        acc = np.zeros(img.size, np.float32)
        np.add.at(acc, idx[:300000], 1.0)
        out = img.ravel()[idx]
        img.ravel()[idx] = out * 0.5
        best = min(best, time.perf_counter() - t0)
    del a2
    return f"host probe {best:.4f} s ({time.strftime('%H:%M:%S')}, load {os.getloadavg()[0]:.2f})"


def _max_angle_deg(q_a: np.ndarray, q_b: np.ndarray) -> float:
    return float(np.degrees(np.max(quat.angle_between(q_a, q_b))))


def thread_setting() -> str:
    return ", ".join(f"{var}={os.environ.get(var, 'unset')}" for var in _THREAD_VARS)


def timed(imu: ImuSamples, solver: str, options: SolverOptions | None = None) -> tuple[SolveResult, float]:
    """Solve and return (result, CPU seconds of this process during the call).

    Wall time (SolveResult.seconds) is what the targets are about, but on a shared, oversubscribed machine
    it mostly measures the other processes; CPU time is the load-independent figure, so both are printed.
    """
    t0 = time.process_time()
    result = solve(imu, solver, options)
    return result, time.process_time() - t0


def compare(imu: ImuSamples, label: str, pgd_iterations: int = 1000) -> None:
    pgd, pgd_cpu = timed(imu, "pgd", SolverOptions(max_iterations=pgd_iterations, tolerance=0.0))
    gn_o, gn_o_cpu = timed(imu, "gn", SolverOptions(cost="original"))
    gn_f, gn_f_cpu = timed(imu, "gn")
    print(
        f"\n{label}: T = {imu.t_s.shape[0]}, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(
        f"  {'solver':<14}{'iters':>6}{'wall s':>9}{'cpu s':>9}{'orig cost':>14}{'min. cost':>14}{'|grad|':>10}"
    )
    rows = [
        (f"pgd-{pgd_iterations}", pgd, pgd_cpu),
        ("gn original", gn_o, gn_o_cpu),
        ("gn full", gn_f, gn_f_cpu),
    ]
    for name, r, cpu in rows:
        print(
            f"  {name:<14}{r.iterations:>6}{r.seconds:>9.3f}{cpu:>9.3f}{r.final_original_cost:>14.6f}"
            f"{r.final_cost:>14.6g}{r.gradient_norm:>10.3g}"
        )
    print(
        f"  speed-up pgd/gn(original): wall {pgd.seconds / gn_o.seconds:.0f}x, cpu {pgd_cpu / gn_o_cpu:.0f}x; "
        f"pgd/gn(full): wall {pgd.seconds / gn_f.seconds:.0f}x, cpu {pgd_cpu / gn_f_cpu:.0f}x; "
        f"gn original cost {'<=' if gn_o.final_original_cost <= pgd.final_original_cost else '>'} pgd's"
    )
    T = imu.t_s.shape[0]
    print(
        "  per sample per iteration (wall): "
        f"gn original {gn_o.seconds / T / max(gn_o.iterations, 1) * 1e6:.2f} us, "
        f"gn full {gn_f.seconds / T / max(gn_f.iterations, 1) * 1e6:.2f} us"
    )
    if gn_f.bias_rad_s is not None:
        print(f"  gn full bias estimate (rad/s): {np.array2string(gn_f.bias_rad_s, precision=5)}")


def all_sets() -> None:
    print("\nECE276A train sets, cost='original': final original cost (lower is better)")
    print(
        f"  {'set':>4}{'T':>7}{'pgd-1000':>14}{'gn':>14}{'gn<=pgd':>9}{'pgd cpu s':>11}{'gn cpu s':>10}{'ratio':>7}"
    )
    ok = True
    for n in range(1, 10):
        imu = ece276a_imu(n)
        pgd, pgd_cpu = timed(imu, "pgd", PGD_1000)
        gn, gn_cpu = timed(imu, "gn", SolverOptions(cost="original"))
        better = gn.final_original_cost <= pgd.final_original_cost
        ok &= better
        print(
            f"  {n:>4}{imu.t_s.shape[0]:>7}{pgd.final_original_cost:>14.6f}{gn.final_original_cost:>14.6f}"
            f"{'yes' if better else 'NO':>9}{pgd_cpu:>11.2f}{gn_cpu:>10.3f}{pgd_cpu / gn_cpu:>7.0f}"
        )
    print(f"  GN <= PGD-1000 on every set: {ok}")


SYNTHETIC_BIAS = np.array([0.02, -0.01, 0.015])  # rad/s, constant, no rest in the synthetic motion


def synthetic(T: int, rate_hz: float = 100.0, seed: int = 0) -> ImuSamples:
    rng = np.random.default_rng(seed)
    t = np.arange(T) / rate_hz
    amp = np.array([0.9, 0.7, 1.6])
    freq = np.array([0.13, 0.27, 0.19])
    phi = np.stack([amp[i] * np.sin(2 * np.pi * freq[i] * t) for i in range(3)], -1)
    q = quat.from_rotvec(phi)
    omega = body_rates(t, q) + SYNTHETIC_BIAS + rng.normal(0, 0.01, (T, 3))
    acc = quat.rotate(quat.conjugate(q), np.array([0.0, 0.0, 1.0])) + rng.normal(0, 0.02, (T, 3))
    return ImuSamples(t_s=t, omega_body_rad_s=omega, acc_body_g=acc, source="synthetic")


def scaling(max_t: int) -> None:
    print("\nGN scaling, default cost='full' (bias state, Cauchy gravity loss), synthetic 100 Hz")
    print(
        "  wall s: the solve alone (SolveResult.seconds); cpu s: the whole solve() call (input checks, weights,"
        " initial bias and trajectory, solve); per iter: wall us per sample per iteration"
    )
    print(
        f"  {'T':>9}{'iters':>6}{'wall s':>9}{'cpu s':>9}{'cpu us/sample':>15}{'per iter':>10}{'load':>6}"
        f"{'final cost':>16}  bias estimate (true {SYNTHETIC_BIAS.tolist()})"
    )
    T = 1000
    while T <= max_t:
        imu = synthetic(T)
        r, cpu = timed(imu, "gn")
        per = cpu / T * 1e6
        per_it = r.seconds / T / max(r.iterations, 1) * 1e6
        bias = "" if r.bias_rad_s is None else np.array2string(np.asarray(r.bias_rad_s), precision=5)
        print(
            f"  {T:>9}{r.iterations:>6}{r.seconds:>9.3f}{cpu:>9.3f}{per:>15.2f}{per_it:>10.3f}"
            f"{os.getloadavg()[0]:>6.1f}{r.final_cost:>16.6f}  {bias}"
        )
        T *= 10
    if max_t >= 1_000_000:
        # The longest recording's bias component along body z is weakly observable (its first-order effect on
        # the tilt averages out over the periodic motion): GN creeps along that valley with steps whose cost
        # decrease is below the default relative tolerance 1e-6 well before the minimum. Show the minimum.
        T = 1_000_000
        r, cpu = timed(synthetic(T), "gn", SolverOptions(tolerance=1e-7))
        bias = "" if r.bias_rad_s is None else np.array2string(np.asarray(r.bias_rad_s), precision=5)
        print(
            f"  {T:>9}{r.iterations:>6}{r.seconds:>9.3f}{cpu:>9.3f}{cpu / T * 1e6:>15.2f}"
            f"{r.seconds / T / max(r.iterations, 1) * 1e6:>10.3f}{os.getloadavg()[0]:>6.1f}"
            f"{r.final_cost:>16.6f}  {bias}  (tolerance 1e-7)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="PGD with 100 iterations on BROAD, T up to 1e5")
    ap.add_argument("--skip-sets", action="store_true", help="skip the sets 1-9 table")
    ap.add_argument("--max-t", type=int, default=1_000_000)
    ap.add_argument("--threads", default="1", help="BLAS/OpenMP threads (default 1; 'env': leave as set)")
    args = ap.parse_args()
    print(f"data: {DATA}")
    print(f"threads: {thread_setting()} (--threads {args.threads}); {os.cpu_count()} cores")
    print(host_probe())
    compare(ece276a_imu(1), "ECE276A set 1")
    trials = broad_trials()
    if trials:
        imu = broad_imu(trials[0])
        compare(imu, f"BROAD {trials[0].stem}", pgd_iterations=100 if args.quick else 1000)
        print(
            "  every BROAD trial: gn with the default full cost, and with the BROAD preset the accuracy bench uses"
            " (presets.SOLVER_PRESETS['broad']: backward timing, specific-force model with a velocity state)"
        )
        print(
            "  stop check: largest angle (deg) and relative cost gap to a tolerance-1e-10 solve of the same"
            " cost (not timed)"
        )
        preset = preset_options(SolverOptions(), "broad")
        slowest: dict[str, tuple[float, str]] = {}
        for trial in trials:
            imu = broad_imu(trial)
            for name, options in (("full", SolverOptions()), ("preset", preset)):
                r, cpu = timed(imu, "gn", options)
                tight = solve(imu, "gn", replace(options, tolerance=1e-10, max_iterations=200))
                gap = (r.final_cost - tight.final_cost) / tight.final_cost
                per_it = r.seconds / imu.t_s.shape[0] / max(r.iterations, 1) * 1e6
                print(
                    f"  {trial.stem:<45} {name:<7}T={imu.t_s.shape[0]:>6} {r.iterations:>3} it, "
                    f"wall {r.seconds:.3f} s, cpu {cpu:.3f} s, {per_it:.2f} us/sample/it (wall), "
                    f"cost {r.final_cost:.6g}, stop check {_max_angle_deg(r.q_world_body, tight.q_world_body):.4f}"
                    f" deg {gap:.1e}, load {os.getloadavg()[0]:.1f}"
                )
                if r.seconds > slowest.get(name, (0.0, ""))[0]:
                    slowest[name] = (r.seconds, trial.stem)
        for name, (seconds, stem) in slowest.items():
            print(f"  slowest BROAD trial, {name}: {seconds:.3f} s ({stem})")
    if not args.skip_sets:
        all_sets()
    scaling(min(args.max_t, 100_000) if args.quick else args.max_t)
    print(host_probe())


if __name__ == "__main__":
    main()
