"""The accuracy benchmark behind ``orientrack bench``: our solvers against five peer filters, on real data.

Recordings:
    * ECE276A train sets 1-9, each calibrated by leave-one-out: :func:`orientrack.calibration_fit.fit_calibration`
      runs on the OTHER train sets (never the evaluated set's own ground truth), and the learned scales, clock
      offset and body alignment are applied to the held-out set (its biases come from its own static interval).
      Gyro lock-ups (:func:`orientrack.dropouts.detect_gyro_dropouts`) are handed to our solvers and to the
      scorer (``rms_segment_aligned_deg``); the peers have no such input and get the same samples.
    * Every BROAD trial found (``broad/data_mat/*.mat``), already calibrated, scored on its movement mask,
      6-axis, with the heading offset removed (``rms_heading_aligned_deg``; BROAD's own metric).

Methods: our ``gyro``, ``pgd`` and ``gn`` (:func:`orientrack.trajectory.solve`, default options) and the peers
of :mod:`orientrack.peers`, all on the same calibrated samples. Our solvers start at q0 = identity; the peers
find their initial tilt from the accelerometer and keep their own heading; ``rms_heading_aligned_deg`` removes
that difference, ``rms_deg`` does not (it is the ECE276A metric, which assumes a start at identity).

Scores are :func:`orientrack.evaluate.score_trajectory`. Seconds are the wall time of the method alone (the
solver's own ``seconds`` for ours, the wrapper call for a peer), on this machine, one core.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from orientrack.bench.table import SCORE_KEYS, BenchResult, with_summaries, write_bench
from orientrack.data import GroundTruth, ImuSamples, RawImu
from orientrack.errors import OrientrackError
from orientrack.peers import GYRO_TIMINGS, PEERS, run_peer

Array = NDArray[np.float64]
Progress = Callable[[str, int, int], None]
"""progress(stage, done, total), as in :mod:`orientrack.pipeline`."""

OUR_METHODS: tuple[str, ...] = ("gyro", "pgd", "gn")
METHODS: tuple[str, ...] = OUR_METHODS + PEERS
"""Every method :func:`run_bench` knows, in table order."""


QUICK_ECE_SETS: tuple[int, ...] = (1, 3)
QUICK_METHODS: tuple[str, ...] = ("gn", "offline_vqf")
QUICK_ECE_SECONDS = 15.0
QUICK_BROAD_SECONDS = 20.0


# --------------------------------------------------------------------------------------------------- data sets


@dataclass(frozen=True)
class _EceSet:
    number: int
    raw: RawImu
    truth: GroundTruth
    dropouts: list[tuple[int, int]]


def _ece_root(data_dir: Path) -> Path:
    return data_dir / "ece276a" if (data_dir / "ece276a").is_dir() else data_dir


def find_ece_sets(data_dir: Path) -> list[tuple[int, Path, Path]]:
    """ECE276A train sets with both an IMU and a VICON file.

    Args:
        data_dir: the data root (holding ``ece276a/``) or the ``ece276a`` folder itself.
    Returns:
        [(set number, imu path, vicon path)] sorted by set number.
    """
    root = _ece_root(Path(data_dir))
    imu_dir, vicon_dir = root / "trainset" / "imu", root / "trainset" / "vicon"
    found = []
    for p in imu_dir.glob("imuRaw*.p"):
        m = re.fullmatch(r"imuRaw(\d+)\.p", p.name)
        vicon = vicon_dir / f"viconRot{m.group(1)}.p" if m else None
        if m and vicon is not None and vicon.exists():
            found.append((int(m.group(1)), p, vicon))
    return sorted(found)


def find_broad_trials(data_dir: Path) -> list[Path]:
    """BROAD trial files: ``broad/data_mat/*.mat`` under the data root (or ``data_mat/*.mat``, ``*.mat``).

    Args:
        data_dir: the data root, its ``broad`` folder or the ``data_mat`` folder.
    Returns:
        Sorted paths.
    """
    data_dir = Path(data_dir)
    for folder in (data_dir / "broad" / "data_mat", data_dir / "data_mat"):
        if folder.is_dir():
            return sorted(folder.glob("*.mat"))
    return []


def _truncate_raw(raw: RawImu, seconds: float | None) -> RawImu:
    if seconds is None:
        return raw
    n = int(np.searchsorted(raw.t_s, raw.t_s[0] + seconds))
    return RawImu(raw.t_s[:n], raw.acc_counts[:n], raw.gyro_counts[:n], raw.source)


def _truncate_truth(truth: GroundTruth, t_end_s: float) -> GroundTruth:
    n = int(np.searchsorted(truth.t_s, t_end_s, side="right"))
    return GroundTruth(truth.t_s[:n], truth.R_world_body[:n], truth.source)


def _load_ece(
    sets: Sequence[tuple[int, Path, Path]], seconds: float | None, progress: Progress | None
) -> list[_EceSet]:
    from orientrack import dropouts, io

    loaded = []
    for k, (number, imu_path, vicon_path) in enumerate(sets):
        _tick(progress, "load ece276a", k, len(sets))
        raw = _truncate_raw(io.load_imu(imu_path), seconds)
        truth = io.load_vicon(vicon_path)
        if seconds is not None:
            truth = _truncate_truth(truth, float(raw.t_s[-1]) + 1.0)
        loaded.append(_EceSet(number, raw, truth, list(dropouts.detect_gyro_dropouts(raw))))
    _tick(progress, "load ece276a", len(sets), len(sets))
    return loaded


def _truncate_broad(trial: Any, seconds: float | None) -> Any:
    """Keep the rest before the first movement plus ``seconds`` of the trial from there on."""
    if seconds is None:
        return trial
    from dataclasses import replace

    movement = np.asarray(trial.movement, dtype=bool)
    start = int(np.argmax(movement)) if movement.any() else 0
    n = min(len(trial.imu.t_s), start + int(round(seconds * trial.rate_hz)))
    imu = trial.imu
    return replace(
        trial,
        imu=ImuSamples(imu.t_s[:n], imu.omega_body_rad_s[:n], imu.acc_body_g[:n], imu.source),
        truth=GroundTruth(trial.truth.t_s[:n], trial.truth.R_world_body[:n], trial.truth.source),
        movement=movement[:n],
    )


# --------------------------------------------------------------------------------------------------- methods


def _tick(progress: Progress | None, stage: str, done: int, total: int) -> None:
    if progress is not None:
        progress(stage, done, total)


def run_method(
    method: str,
    imu: ImuSamples,
    dropout_intervals: Sequence[tuple[int, int]] | None = None,
    options: Any = None,
    peer_timing: str = "native",
) -> tuple[Array, float, dict[str, Any]]:
    """Run one benchmark method on calibrated samples.

    Args:
        method: one of :data:`METHODS`.
        imu: calibrated samples.
        dropout_intervals: gyro lock-ups [start, end) (our solvers only; the peers cannot use them).
        options: :class:`orientrack.trajectory.SolverOptions` for our solvers (None: defaults).
        peer_timing: ``gyro_timing`` of :func:`orientrack.peers.run_peer`.
    Returns:
        (q_world_body (N, 4) wxyz, seconds of the method alone, info dict).
    """
    if method not in METHODS:
        raise OrientrackError(f"expected a method in {METHODS}, got {method!r}")
    if method in PEERS:
        t0 = time.perf_counter()
        q = run_peer(method, imu, gyro_timing=peer_timing)
        return q, time.perf_counter() - t0, {}
    from orientrack import dropouts, trajectory

    mask = dropouts.dropout_mask(len(imu.t_s), list(dropout_intervals)) if dropout_intervals else None
    t0 = time.perf_counter()
    result = trajectory.solve(imu, solver=method, options=options, dropout_mask=mask)
    wall = time.perf_counter() - t0
    seconds = float(getattr(result, "seconds", wall) or wall)
    info = {
        "iterations": int(getattr(result, "iterations", 0)),
        "final_original_cost": float(getattr(result, "final_original_cost", math.nan)),
        "converged": bool(getattr(result, "converged", True)),
    }
    return np.asarray(result.q_world_body, dtype=float), seconds, info


def _score_row(scores: Any, dataset: str) -> dict[str, float]:
    row = {k: float(getattr(scores, k, math.nan)) for k in SCORE_KEYS}
    if dataset.startswith("broad"):  # BROAD has no gyro dropouts: the segment score is ECE only
        row["rms_segment_aligned_deg"] = math.nan
    return row


# --------------------------------------------------------------------------------------------------- the run

CLOCK_OFFSETS: tuple[str, ...] = ("learned", "per_recording")
BROAD_CALIBRATIONS: tuple[str, ...] = ("none", "leave_one_out")
"""How BROAD's samples reach the methods: as distributed only, or also (dataset ``broad_loo_calibrated``) corrected
by a rate calibration fitted on the other trials found."""
BROAD_LOO_DATASET = "broad_loo_calibrated"


@dataclass(frozen=True)
class _Setup:
    methods: tuple[str, ...]
    options: Any
    quick: bool
    ece_seconds: float | None
    broad_seconds: float | None
    clock_offset: str
    ece_peer_timing: str
    broad_peer_timing: str
    variants: dict[str, Any] = field(default_factory=dict)
    broad_calibration: str = "none"
    use_preset: bool = True


def run_bench(
    data_dir: Path,
    out_dir: Path | None = None,
    methods: Iterable[str] | None = None,
    quick: bool = False,
    progress: Progress | None = None,
    *,
    ece_sets: Iterable[int] | None = None,
    broad_trials: Iterable[str] | None = None,
    ece_seconds: float | None = None,
    broad_seconds: float | None = None,
    options: Any = None,
    clock_offset: str = "learned",
    ece_peer_timing: str = "forward",
    broad_peer_timing: str = "native",
    variants: dict[str, Any] | None = None,
    broad_calibration: str = "none",
    use_preset: bool = True,
) -> BenchResult:
    """Leave-one-out ECE276A and BROAD accuracy of our solvers and the peers, as one table.

    Args:
        data_dir: the data root holding ``ece276a/`` and ``broad/`` (either may be missing, not both).
        out_dir: if given, ``bench.md`` and ``bench.csv`` are written there (atomically).
        methods: subset of :data:`METHODS` (None: all; quick: :data:`QUICK_METHODS`).
        quick: a smoke run: ECE sets 1 and 3 cut to 15 s with one calibration fitted on the other sets
            (still never on an evaluated set's ground truth), and the first BROAD trial cut to its initial rest
            plus 20 s.
        progress: optional progress(stage, done, total) callback.
        ece_sets: which ECE276A train sets to evaluate (None: all found; quick: 1 and 3).
        broad_trials: BROAD file stems (or unique prefixes such as "06") to evaluate (None: all; quick: the first).
        ece_seconds: cut every evaluated ECE recording to its first seconds (quick sets it).
        broad_seconds: cut every BROAD trial to its initial rest plus this many seconds (quick sets it).
        options: SolverOptions for our solvers (None: defaults); each input's preset fills the fields it leaves at
            their defaults (:func:`orientrack.presets.preset_options`), as ``track`` does.
        clock_offset: VICON-minus-IMU offset used to score an ECE set: "learned" (the median of the training
            sets' offsets: nothing from the evaluated set) or "per_recording" (estimated from the evaluated
            set's VICON with the learned gyro model: an evaluation-time alignment like the heading offset).
        ece_peer_timing: peers' ``gyro_timing`` on ECE276A: "forward" (default), because the learned clock
            offset is fitted with the solvers' zero-order hold (ω_t over [t_t, t_t+1)).
        broad_peer_timing: peers' ``gyro_timing`` on BROAD, whose truth is on the IMU clock: "native"
            (default), the packages' own use, which matches that clock best.
        variants: extra named GN configurations {name: SolverOptions}, run after the methods and shown as
            their own columns (e.g. {"gn_fixed_bias": SolverOptions(estimate_bias=False)}); the preset fills
            their default fields too, so a variant may set a preset field to another value.
        broad_calibration: "none" (BROAD as distributed, the issue's comparison) or "leave_one_out": also every
            evaluated trial corrected by a rate calibration (backward gyro timing) fitted on the OTHER trials found
            and their optical truth, and scored with that calibration's clock offset and body rotation, as
            ``track --calibration`` scores; its rows are the dataset ``broad_loo_calibrated``, and ``extra``
            holds each fit's scale factors, clock offset and body rotation. Needs at least two trials.
        use_preset: apply each input's solver preset (False: ``options`` and ``variants`` as given, for
            ablations).
    Returns:
        The :class:`BenchResult`.
    Raises:
        OrientrackError: no recordings found, or an unknown method / set / trial name / option.
    """
    data_dir = Path(data_dir)
    chosen = tuple(methods) if methods is not None else (QUICK_METHODS if quick else METHODS)
    unknown = [m for m in chosen if m not in METHODS]
    if unknown or not chosen:
        raise OrientrackError(f"expected methods from {METHODS}, got {list(chosen)}")
    chosen = tuple(m for m in METHODS if m in chosen)
    variants = dict(variants or {})
    clash = [v for v in variants if v in METHODS]
    if clash:
        raise OrientrackError(f"expected variant names other than {METHODS}, got {clash}")
    chosen = chosen + tuple(variants)
    if broad_calibration not in BROAD_CALIBRATIONS:
        raise OrientrackError(
            f"expected broad_calibration in {BROAD_CALIBRATIONS}, got {broad_calibration!r}"
        )
    if clock_offset not in CLOCK_OFFSETS:
        raise OrientrackError(f"expected clock_offset in {CLOCK_OFFSETS}, got {clock_offset!r}")
    for timing in (ece_peer_timing, broad_peer_timing):
        if timing not in GYRO_TIMINGS:
            raise OrientrackError(f"expected a peer timing in {GYRO_TIMINGS}, got {timing!r}")
    if quick:
        ece_seconds = QUICK_ECE_SECONDS if ece_seconds is None else ece_seconds
        broad_seconds = QUICK_BROAD_SECONDS if broad_seconds is None else broad_seconds
    setup = _Setup(
        chosen,
        options,
        quick,
        ece_seconds,
        broad_seconds,
        clock_offset,
        ece_peer_timing,
        broad_peer_timing,
        variants,
        broad_calibration,
        use_preset,
    )

    all_sets = find_ece_sets(data_dir)
    wanted = set(ece_sets) if ece_sets is not None else (set(QUICK_ECE_SETS) if quick else None)
    if wanted is not None and not wanted <= {n for n, _, _ in all_sets}:
        missing = sorted(wanted - {n for n, _, _ in all_sets})
        raise OrientrackError(f"{data_dir}: expected ECE276A train sets {missing} (imuRawN.p + viconRotN.p)")
    broad_paths = all_broad = find_broad_trials(data_dir)
    if broad_trials is not None:
        picked = []
        for name in broad_trials:
            hits = [p for p in broad_paths if p.stem == name or p.stem.startswith(name)]
            if len(hits) != 1:
                raise OrientrackError(
                    f"{data_dir}: expected one BROAD trial matching {name!r}, got {[p.stem for p in hits]}"
                )
            picked.append(hits[0])
        broad_paths = picked
    elif quick:
        broad_paths = broad_paths[:1]
    if not all_sets and not broad_paths:
        raise OrientrackError(
            f"{data_dir}: expected ECE276A trainset/imu/imuRawN.p + trainset/vicon/viconRotN.p or "
            "broad/data_mat/*.mat, found neither"
        )

    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    extra: dict[str, Any] = {"ece276a": {}, "broad": {}, BROAD_LOO_DATASET: {}}
    if all_sets and (wanted is None or wanted):
        rows += _bench_ece(all_sets, wanted, setup, progress, notes, extra)
        notes.append(
            f"ECE276A: clock offset {clock_offset!r}; peers fed with gyro_timing={ece_peer_timing!r}; truth on "
            "regularised VICON stamps, slerped at the IMU time + offset, VICON world levelled with the learned up "
            "direction"
            + (f"; evaluated recordings cut to their first {ece_seconds:g} s" if ece_seconds else "")
        )
    for k, path in enumerate(broad_paths):
        _tick(progress, "broad", k, len(broad_paths))
        rows += _bench_broad(path, setup, extra, all_broad)
    _tick(progress, "broad", len(broad_paths), len(broad_paths))
    if broad_paths:
        notes.append(
            f"BROAD: 6-axis, scored on the movement mask; peers fed with gyro_timing={broad_peer_timing!r}"
            + (f"; trials cut to their initial rest + {broad_seconds:g} s" if broad_seconds else "")
        )
    if broad_paths and broad_calibration == "leave_one_out":
        notes.append(
            f"{BROAD_LOO_DATASET}: each trial's samples corrected by a rate calibration (backward gyro timing) "
            "fitted on the other trials found and their optical truth, and scored with its clock offset and body "
            "rotation; every method gets the corrected samples"
        )
    if not use_preset:
        notes.append("our solvers without the input presets: the options as given (BROAD's gyro timing kept)")
    notes.append(
        "rms_deg aligns the heading at the first scored sample, rms_heading_aligned_deg fits one heading "
        "offset; peers start from their own accelerometer tilt and heading, our solvers from identity"
    )
    result = BenchResult(rows=with_summaries(rows, chosen), methods=chosen, notes=notes, extra=extra)
    if out_dir is not None:
        write_bench(result, Path(out_dir))
    return result


def _with_preset(setup: _Setup, kind: str) -> _Setup:
    """``setup`` with the input's preset on its options and variants; with ``setup.use_preset`` off, only the
    input's own gyro timing (BROAD's), as ``track`` resolves it."""
    from orientrack.presets import SOLVER_PRESETS, preset_options
    from orientrack.trajectory import SolverOptions

    def options(o: Any) -> Any:
        if setup.use_preset:
            return preset_options(o, kind)
        o = o or SolverOptions()
        timing = SOLVER_PRESETS[kind].get("gyro_timing")
        return o if timing is None else replace(o, gyro_timing=timing)

    return replace(
        setup, options=options(setup.options), variants={k: options(v) for k, v in setup.variants.items()}
    )


def _bench_ece(
    all_sets: list[tuple[int, Path, Path]],
    wanted: set[int] | None,
    setup: _Setup,
    progress: Progress | None,
    notes: list[str],
    extra: dict[str, Any],
) -> list[dict[str, Any]]:
    from orientrack import calibration, calibration_fit, dropouts
    from orientrack.pipeline import truth_check_report

    # Our solvers run as ``track --calibration`` runs them: with the preset for a learned calibration.
    setup = _with_preset(setup, "learned")
    # Calibration is always fitted on full recordings; only the evaluated recording is cut in quick mode.
    eval_numbers = sorted(wanted) if wanted is not None else [n for n, _, _ in all_sets]
    loaded = {s.number: s for s in _load_ece(all_sets, None, progress)}
    if setup.quick:
        train = [n for n in loaded if n not in eval_numbers]
        folds = {n: train for n in eval_numbers}
        notes.append(f"quick: one calibration fitted on ECE276A sets {train}, evaluated on {eval_numbers}")
    else:
        folds = {n: [m for m in loaded if m != n] for n in eval_numbers}
        notes.append("ECE276A: leave-one-out calibration, each set scored with a fit on the other train sets")
    fitted: dict[tuple[int, ...], Any] = {}
    rows: list[dict[str, Any]] = []
    for k, number in enumerate(eval_numbers):
        _tick(progress, "ece276a", k, len(eval_numbers))
        key = tuple(folds[number])
        if not key:
            raise OrientrackError(
                f"expected another ECE276A train set to calibrate set {number} on, got none"
            )
        if key not in fitted:
            recs = [(loaded[m].raw, loaded[m].truth) for m in key]
            t0 = time.perf_counter()
            fitted[key] = calibration_fit.fit_calibration(recs, [loaded[m].dropouts for m in key])
            extra.setdefault("fit_seconds", []).append(time.perf_counter() - t0)
        learned = fitted[key]
        held = loaded[number]
        raw = _truncate_raw(held.raw, setup.ece_seconds)
        truth = calibration_fit.truth_for_scoring(held.truth, learned)
        if setup.ece_seconds is not None:
            truth = _truncate_truth(truth, float(raw.t_s[-1]) + 1.0)
        intervals = [(a, min(b, len(raw.t_s))) for a, b in held.dropouts if a < len(raw.t_s)]
        imu = calibration.apply_calibration(raw, calibration_fit.calibration_from_learned(learned, raw))
        if setup.clock_offset == "learned":
            offset_s = float(learned.clock_offset_s)
        else:
            offset_s = float(calibration_fit.estimate_clock_offset(held.raw, held.truth, learned))
        extra["ece276a"][number] = {
            "samples": len(imu.t_s),
            "dropouts": intervals,
            "trained_on": list(key),
            "clock_offset_s": offset_s,
            "gyro_scale_ratio": np.asarray(learned.gyro_scale_ratio).tolist(),
        }
        score_kwargs = dict(
            clock_offset_s=offset_s,
            R_body_truth=learned.R_body_vicon,
            dropouts=intervals or None,
            interpolate=calibration_fit.TRUTH_SLERPED,
        )
        rows += _score_methods(
            f"set{number}", "ece276a", imu, truth, setup, setup.ece_peer_timing, intervals, score_kwargs
        )
        report, note = truth_check_report(
            imu,
            truth,
            clock_offset_s=offset_s,
            interpolate=calibration_fit.TRUTH_SLERPED,
            R_body_truth=learned.R_body_vicon,
            dropout_mask=dropouts.dropout_mask(len(imu.t_s), intervals) if intervals else None,
            gyro_timing=setup.options.gyro_timing,
        )
        extra["ece276a"][number]["truth_check"] = report
        if note:
            notes.append(f"ECE276A set {number}: {note}")
    _tick(progress, "ece276a", len(eval_numbers), len(eval_numbers))
    return rows


def _bench_broad(
    path: Path, setup: _Setup, extra: dict[str, Any], all_trials: list[Path]
) -> list[dict[str, Any]]:
    """One BROAD trial's rows: as distributed, and with ``setup.broad_calibration == "leave_one_out"`` also
    corrected by a rate calibration fitted on the other trials of ``all_trials`` (their truth only)."""
    from orientrack import io

    trial = _truncate_broad(io.load_broad(path), setup.broad_seconds)
    movement = np.asarray(trial.movement, dtype=bool)
    extra["broad"][path.stem] = {"samples": len(trial.imu.t_s), "movement_samples": int(movement.sum())}
    # Our solvers run with what is known of BROAD's sensor (gyro timing, vibration), variants included.
    setup = _with_preset(setup, "broad")
    rows = _score_methods(
        path.stem, "broad", trial.imu, trial.truth, setup, setup.broad_peer_timing, None, dict(mask=movement)
    )
    if setup.broad_calibration == "leave_one_out":
        cal = _broad_loo_calibration(path, all_trials)
        fitted = cal.to_dict()
        extra[BROAD_LOO_DATASET][path.stem] = {
            "trained_on": [p.stem for p in all_trials if p != path],
            **{k: fitted[k] for k in ("gyro_scale_factors", "clock_offset_s", "body_rotation_deg")},
        }
        # A fraction of a sample off the truth's stamps: slerped, as track --calibration looks it up.
        score = dict(
            mask=movement, clock_offset_s=cal.clock_offset_s, R_body_truth=cal.R_body_truth, interpolate=True
        )
        rows += _score_methods(
            path.stem,
            BROAD_LOO_DATASET,
            cal.apply(trial.imu),
            trial.truth,
            setup,
            setup.broad_peer_timing,
            None,
            score,
        )
    return rows


def _broad_loo_calibration(path: Path, all_trials: list[Path]) -> Any:
    """The rate calibration of BROAD's sensor fitted on every trial of ``all_trials`` but ``path`` (whole trials,
    their optical truth, backward gyro timing)."""
    from orientrack import io
    from orientrack.calibration_rates import fit_rate_calibration

    others = [p for p in all_trials if p != path]
    if not others:
        raise OrientrackError(
            f"expected another BROAD trial beside {path.name} to fit a leave-one-out calibration on, got none"
        )
    trials = [io.load_broad(p) for p in others]
    return fit_rate_calibration([(t.imu, t.truth) for t in trials], gyro_timing=io.BROAD_GYRO_TIMING)


def _score_methods(
    recording: str,
    dataset: str,
    imu: ImuSamples,
    truth: GroundTruth,
    setup: _Setup,
    peer_timing: str,
    intervals: list[tuple[int, int]] | None,
    score_kwargs: dict[str, Any],
) -> list[dict[str, Any]]:
    from orientrack import evaluate

    kwargs = dict(score_kwargs)
    dropouts = kwargs.pop("dropouts", None)
    truth_here = evaluate.truth_at_samples(imu.t_s, truth, **kwargs)  # once for every method
    rows = []
    for method in setup.methods:
        if method in setup.variants:
            q, seconds, info = run_method("gn", imu, intervals, setup.variants[method], peer_timing)
        else:
            q, seconds, info = run_method(method, imu, intervals, setup.options, peer_timing)
        scores = evaluate.score_at_samples(q, truth_here, dropouts=dropouts)
        row: dict[str, Any] = {"dataset": dataset, "recording": recording, "method": method}
        row.update(_score_row(scores, dataset))
        row["seconds"] = float(seconds)
        row.update({f"_{k}": v for k, v in info.items()})
        rows.append(row)
    return rows
