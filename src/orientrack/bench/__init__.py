"""The accuracy benchmark behind ``orientrack bench``: :mod:`~orientrack.bench.run` runs our solvers and five peer
filters on ECE276A (leave-one-out calibration) and BROAD, :mod:`~orientrack.bench.table` holds the table they fill,
its summaries, the issue-4 targets checked on it and its files."""

from orientrack.bench.run import (
    CLOCK_OFFSETS,
    METHODS,
    OUR_METHODS,
    QUICK_ECE_SETS,
    QUICK_METHODS,
    find_broad_trials,
    find_ece_sets,
    run_bench,
    run_method,
)
from orientrack.bench.table import (
    COLUMNS,
    SCORE_KEYS,
    BenchResult,
    check_targets,
    format_targets,
    with_summaries,
    write_bench,
)

__all__ = [
    "CLOCK_OFFSETS",
    "COLUMNS",
    "METHODS",
    "OUR_METHODS",
    "QUICK_ECE_SETS",
    "QUICK_METHODS",
    "SCORE_KEYS",
    "BenchResult",
    "check_targets",
    "find_broad_trials",
    "find_ece_sets",
    "format_targets",
    "run_bench",
    "run_method",
    "with_summaries",
    "write_bench",
]
