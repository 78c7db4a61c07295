"""Full accuracy benchmark: leave-one-out ECE276A sets 1-9 and every BROAD trial, our solvers vs five peers.

Usage:
    python benchmarks/accuracy.py [--data DIR] [--out DIR] [--methods gn,offline_vqf,...] [--quick]

Prints the tables (markdown) and the issue-4 target checks; with --out also writes bench.md / bench.csv there.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

from orientrack.bench import METHODS, check_targets, format_targets, run_bench

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--data", type=Path, default=Path(os.environ.get("ORIENTRACK_DATA", REPO.parent / "shared" / "data"))
    )
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument(
        "--variants",
        action="store_true",
        help="also run GN variants: fixed bias (estimate_bias=False) and a tight bias prior (0.002 rad/s)",
    )
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore", DeprecationWarning)

    started = time.perf_counter()

    def progress(stage: str, done: int, total: int) -> None:
        print(f"[{time.perf_counter() - started:7.1f} s] {stage} {done}/{total}", file=sys.stderr, flush=True)

    result = run_bench(
        args.data, args.out, methods=args.methods.split(","), quick=args.quick, progress=progress
    )
    print(result.summary_markdown())
    print(result.to_markdown())
    print("## Targets (issue 4)\n")
    print(format_targets(check_targets(result)))
    fits = result.extra.get("fit_seconds", [])
    if fits:
        print(f"calibration fits: {len(fits)}, {sum(fits) / len(fits):.2f} s each on average")
    print(f"total {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
