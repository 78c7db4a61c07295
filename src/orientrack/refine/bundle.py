"""Rotation-only bundle adjustment: refine every frame's R_world_cam from verified feature matches.

Cost (robust, Huber on each 3-vector residual):

    sum over matches m=(i, j):  rho(| f (R_world_ci b_i - R_world_cj b_j) |)           image term, ~pixels
  + sum over prior edges (k, l): rho(| w log(Z_kl^T R_world_ck^T R_world_cl) |)         IMU relative-rotation prior

with f the focal length in pixels (so a residual of 1 is about one pixel of misalignment), b unit bearings,
Z_kl = R_init_k^T R_init_l the relative rotation of the initial (IMU) trajectory and w = prior_weight in pixels
per radian. The gauge (one global rotation) is fixed by holding an anchor frame at its initial value.
Solved by Levenberg-Marquardt on right perturbations R ⊕ δ = R exp(δ^), with scipy.sparse normal equations
(the pair graph has loop closures, so it is not a chain).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, NDArray

from orientrack import quat, so3
from orientrack.errors import OrientrackError
from orientrack.refine.features import FEATURES, PairMatch, detect, match_pair

Array = NDArray[np.float64]
Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class RefineOptions:
    """Tuning knobs of :func:`refine_rotations`.

    Attributes:
        prior_weight: weight of the initial trajectory's relative rotations between consecutive frames, in
            pixels per radian (100 means a 1 degree disagreement costs like a 1.7 px match); 0 disables the
            prior (photo sets without an IMU).
        prior_huber_px: Huber threshold of the prior residual (so an IMU dropout does not fight the images).
        huber_px: Huber threshold of the image residual, pixels.
        max_pair_gap: frames i, j with |i - j| <= max_pair_gap are always tried as a pair.
        loop_closures: also try frames that look the same way (by the current estimate) but are far apart in time.
        loop_max_angle_deg: optical axes closer than this are loop-closure candidates; None = the horizontal FOV.
        max_loops_per_frame: loop-closure candidates per frame (spread over time); None tries every candidate
            (use it for small photo sets started from the identity, where every pair is a candidate).
        feature: "orb" or "sift".
        n_features: keypoints per frame.
        ratio: Lowe ratio test threshold.
        ransac_threshold_px: rotation-model inlier threshold, pixels.
        min_inliers: a pair with fewer inliers is rejected.
        verify_beta: a pair also needs more than 8 + verify_beta × (ratio-test matches) inliers (Brown & Lowe's
            0.3; lower it for wide-baseline photo sets where most matches fall outside the overlap).
        max_matches_per_pair: inliers kept per pair (strided), bounds the problem size.
        max_pair_rms_px: after a solve, pairs whose RMS residual exceeds this (and 3x the median pair) are
            dropped as false (consistently wrong) matches and the adjustment is redone.
        max_side_px: frames are downscaled to this longest side for detection only.
        init: "graph" re-initialises from a maximum spanning tree of the verified pairs (needed when the initial
            rotations are far off, e.g. identity or an IMU dropout); "given" starts from q_world_cam_init.
        anchor: frame held at its initial rotation (fixes the gauge); if it has no verified pair the best
            connected frame is used instead.
        max_iterations: Levenberg-Marquardt iterations per solve.
        seed: RANSAC seed.
    """

    prior_weight: float = 100.0
    prior_huber_px: float = 5.0
    huber_px: float = 2.0
    max_pair_gap: int = 3
    loop_closures: bool = True
    loop_max_angle_deg: float | None = None
    max_loops_per_frame: int | None = 3
    feature: str = "sift"
    n_features: int = 1000
    ratio: float = 0.8
    ransac_threshold_px: float = 3.0
    min_inliers: int = 15
    verify_beta: float = 0.3
    max_matches_per_pair: int = 200
    max_pair_rms_px: float = 3.0
    max_side_px: int = 1000
    init: str = "graph"
    anchor: int = 0
    max_iterations: int = 30
    seed: int = 0


@dataclass(frozen=True)
class RefineResult:
    """Output of :func:`refine_rotations`.

    Attributes:
        q_world_cam: (K, 4) wxyz refined camera orientations (rejected frames: carried by the prior, or unchanged).
        pairs_used: (P, 2) int frame index pairs (i < j) whose matches entered the adjustment.
        inlier_counts: (P,) int RANSAC inliers of each used pair.
        rejected_frames: (R,) int frames with no verified link to the main group of frames.
        cost_history: robust cost of the final adjustment (the one after the last loop-closure search) after
            each accepted Levenberg-Marquardt step; the first entry is its starting cost.
        seconds: wall-clock time of the whole refinement.
        rms_px: (P,) RMS length of the image residual vectors of each used pair after refinement, pixels.
    """

    q_world_cam: Array
    pairs_used: NDArray[np.int64]
    inlier_counts: NDArray[np.int64]
    rejected_frames: NDArray[np.int64]
    cost_history: list[float]
    seconds: float
    rms_px: Array = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class BundleProblem:
    """The flattened data of a rotation-only adjustment (all matches of all pairs stacked).

    Attributes:
        frame_i, frame_j: (M,) int frames of each match.
        bearings_i, bearings_j: (M, 3) unit bearings in the two camera frames.
        scale_px: (M,) focal length used to express the residual in pixels.
        prior_edges: (E, 2) int consecutive-frame edges of the prior.
        Z_prior: (E, 3, 3) prior relative rotations R_ck_cl.
        prior_weight: pixels per radian.
    """

    frame_i: NDArray[np.int64]
    frame_j: NDArray[np.int64]
    bearings_i: Array
    bearings_j: Array
    scale_px: Array
    prior_edges: NDArray[np.int64]
    Z_prior: Array
    prior_weight: float


def image_residuals(
    R_world_cam: Array, problem: BundleProblem, jacobian: bool = False
) -> tuple[Array, sp.csr_matrix | None]:
    """Image residuals r_m = f (R_world_ci b_i - R_world_cj b_j) and their Jacobian.

    Jacobian with respect to right perturbations R_k exp(δ_k^): ∂r/∂δ_i = -f R_i b_i^, ∂r/∂δ_j = f R_j b_j^.

    Args:
        R_world_cam: (K, 3, 3) camera orientations.
        problem: the stacked matches.
        jacobian: also return the (3M, 3K) sparse Jacobian.
    Returns:
        ((3M,) residuals in pixels, Jacobian or None).
    """
    Ri = R_world_cam[problem.frame_i]
    Rj = R_world_cam[problem.frame_j]
    s = problem.scale_px[:, None]
    wi = np.einsum("mab,mb->ma", Ri, problem.bearings_i)
    wj = np.einsum("mab,mb->ma", Rj, problem.bearings_j)
    r = (s * (wi - wj)).ravel()
    if not jacobian:
        return r, None
    K = R_world_cam.shape[0]
    A = -s[:, :, None] * (Ri @ so3.hat(problem.bearings_i))
    B = s[:, :, None] * (Rj @ so3.hat(problem.bearings_j))
    J = _block_sparse(A, B, problem.frame_i, problem.frame_j, K)
    return r, J


def prior_residuals(
    R_world_cam: Array, problem: BundleProblem, jacobian: bool = False
) -> tuple[Array, sp.csr_matrix | None]:
    """Prior residuals r_e = w log(Z_kl^T R_k^T R_l) and their Jacobian.

    With φ = log(E), E = Z^T R_k^T R_l: ∂r/∂δ_l = w J_r^{-1}(φ), ∂r/∂δ_k = -w J_r^{-1}(φ) R_l^T R_k.

    Args:
        R_world_cam: (K, 3, 3) camera orientations.
        problem: the problem (prior_edges, Z_prior, prior_weight).
        jacobian: also return the (3E, 3K) sparse Jacobian.
    Returns:
        ((3E,) residuals in pixel-equivalents, Jacobian or None).
    """
    K = R_world_cam.shape[0]
    e = problem.prior_edges
    if len(e) == 0 or problem.prior_weight == 0.0:
        return np.zeros(0), (sp.csr_matrix((0, 3 * K)) if jacobian else None)
    Rk = R_world_cam[e[:, 0]]
    Rl = R_world_cam[e[:, 1]]
    E = np.swapaxes(problem.Z_prior, -1, -2) @ np.swapaxes(Rk, -1, -2) @ Rl
    phi = so3.log(E)
    w = problem.prior_weight
    r = (w * phi).ravel()
    if not jacobian:
        return r, None
    Jinv = so3.right_jacobian_inv(phi)
    A = -w * Jinv @ np.swapaxes(Rl, -1, -2) @ Rk
    B = w * Jinv
    return r, _block_sparse(A, B, e[:, 0], e[:, 1], K)


def _block_sparse(A: Array, B: Array, ci: NDArray[np.int64], cj: NDArray[np.int64], K: int) -> sp.csr_matrix:
    # Rows 3m..3m+2 hold block A at columns 3 ci[m].. and block B at columns 3 cj[m]..
    M = A.shape[0]
    rows = np.broadcast_to((3 * np.arange(M))[:, None, None] + np.arange(3)[None, :, None], (M, 3, 3))
    cols_i = np.broadcast_to((3 * ci)[:, None, None] + np.arange(3)[None, None, :], (M, 3, 3))
    cols_j = np.broadcast_to((3 * cj)[:, None, None] + np.arange(3)[None, None, :], (M, 3, 3))
    data = np.concatenate([A.ravel(), B.ravel()])
    rr = np.concatenate([rows.ravel(), rows.ravel()])
    cc = np.concatenate([cols_i.ravel(), cols_j.ravel()])
    return sp.csr_matrix((data, (rr, cc)), shape=(3 * M, 3 * K))


def _huber(r: Array, delta: float) -> tuple[float, Array]:
    # Per 3-vector Huber: cost and IRLS weights (one per vector, repeated to 3 rows).
    n = np.linalg.norm(r.reshape(-1, 3), axis=1)
    quad = n <= delta
    cost = np.where(quad, 0.5 * n**2, delta * (n - 0.5 * delta))
    w = np.where(quad, 1.0, delta / np.maximum(n, 1e-300))
    return float(cost.sum()), np.repeat(w, 3)


def robust_cost(R_world_cam: Array, problem: BundleProblem, huber_px: float, prior_huber_px: float) -> float:
    """Total robust cost of the adjustment at R_world_cam (see the module docstring)."""
    ri, _ = image_residuals(R_world_cam, problem)
    rp, _ = prior_residuals(R_world_cam, problem)
    return _huber(ri, huber_px)[0] + (_huber(rp, prior_huber_px)[0] if len(rp) else 0.0)


def solve_bundle(
    R_init: Array,
    problem: BundleProblem,
    free: NDArray[np.bool_],
    huber_px: float = 2.0,
    prior_huber_px: float = 5.0,
    max_iterations: int = 30,
    tol: float = 1e-7,
) -> tuple[Array, list[float]]:
    """Levenberg-Marquardt on right perturbations, iteratively reweighted for the Huber loss.

    Args:
        R_init: (K, 3, 3) starting orientations.
        problem: stacked matches and prior.
        free: (K,) frames that may move (the others stay fixed).
        huber_px, prior_huber_px: Huber thresholds.
        max_iterations: LM iterations.
        tol: stop when the relative cost decrease falls below this.
    Returns:
        ((K, 3, 3) refined orientations, cost after each accepted step, first entry the start).
    """
    R = R_init.copy()
    K = R.shape[0]
    cols = np.flatnonzero(np.repeat(free, 3))
    cost = robust_cost(R, problem, huber_px, prior_huber_px)
    history = [cost]
    if cols.size == 0:
        return R, history
    lam = 1e-4
    for _ in range(max_iterations):
        ri, Ji = image_residuals(R, problem, jacobian=True)
        rp, Jp = prior_residuals(R, problem, jacobian=True)
        _, wi = _huber(ri, huber_px)
        _, wp = _huber(rp, prior_huber_px) if len(rp) else (0.0, np.zeros(0))
        r = np.concatenate([ri, rp])
        w = np.concatenate([wi, wp])
        J = sp.vstack([Ji, Jp]).tocsc()[:, cols]
        JtW = J.T.multiply(w[None, :]).tocsr()
        H = (JtW @ J).tocsc()
        g = JtW @ r
        diag = H.diagonal()
        improved = False
        while lam < 1e10:
            A = H + sp.diags(lam * np.maximum(diag, 1e-6 * max(diag.max(), 1.0)), format="csc")
            dx = spla.spsolve(A, -g)
            delta = np.zeros(3 * K)
            delta[cols] = dx
            R_new = R @ so3.exp(delta.reshape(K, 3))
            new_cost = robust_cost(R_new, problem, huber_px, prior_huber_px)
            if new_cost < cost:
                improved = True
                rel = (cost - new_cost) / max(cost, 1e-300)
                R, cost = R_new, new_cost
                history.append(cost)
                lam = max(lam / 10.0, 1e-9)
                break
            lam *= 10.0
        if not improved or rel < tol:
            break
    return R, history


def _as_intrinsics(K_matrix: ArrayLike, n_frames: int) -> Array:
    Km = np.asarray(K_matrix, dtype=float)
    if Km.shape == (3, 3):
        return np.broadcast_to(Km, (n_frames, 3, 3)).copy()
    if Km.shape == (n_frames, 3, 3):
        return Km.copy()
    raise OrientrackError(f"expected K_matrix of shape (3, 3) or ({n_frames}, 3, 3), got {Km.shape}")


def _check_image(im: NDArray[np.uint8], k: int) -> NDArray[np.uint8]:
    a = np.asarray(im)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise OrientrackError(f"expected frame {k} as (H, W, 3) uint8 RGB, got {a.dtype} {a.shape}")
    return a


def _loop_candidates(
    R_world_cam: Array, tried: set[tuple[int, int]], max_angle_rad: float, gap: int, per_frame: int | None
) -> list[tuple[int, int]]:
    # Optical axes (camera z) in world; frames that look the same way but are far apart in time.
    axes = R_world_cam[:, :, 2]
    cosang = np.clip(axes @ axes.T, -1.0, 1.0)
    K = len(axes)
    out: list[tuple[int, int]] = []
    for i in range(K):
        js = np.flatnonzero((cosang[i] > np.cos(max_angle_rad)) & (np.arange(K) > i + gap))
        js = js[np.argsort(-cosang[i, js])]
        chosen: list[int] = []
        for j in js:
            if per_frame is not None and len(chosen) >= per_frame:
                break
            if per_frame is not None and any(abs(int(j) - c) <= gap for c in chosen):
                continue
            chosen.append(int(j))
            if (i, int(j)) not in tried:
                out.append((i, int(j)))
    return out


def _components(K: int, edges: list[tuple[int, int]]) -> NDArray[np.int64]:
    if not edges:
        return np.arange(K)
    e = np.array(edges)
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(K, K))
    _, labels = csgraph.connected_components(A, directed=False)
    return labels


def _tree_init(
    R_start: Array,
    placed: NDArray[np.bool_],
    pairs: list[PairMatch],
    prior_edges: NDArray[np.int64],
    Z_prior: Array,
    root: int,
) -> Array:
    """Place frames by walking a maximum spanning tree (strong image pairs first, prior edges as bridges)."""
    K = R_start.shape[0]
    rel: dict[tuple[int, int], Array] = {}
    rows, cols, wts = [], [], []
    for p in pairs:
        # R_world_cj = R_world_ci R_ci_cj with R_ci_cj = R_cj_ci^T.
        rel[(p.i, p.j)] = p.R_cj_ci.T
        rows.append(p.i)
        cols.append(p.j)
        wts.append(1.0 / (1.0 + p.n_inliers))
    for (k, m), Z in zip(prior_edges.tolist(), Z_prior, strict=True):
        if (k, m) not in rel:
            rel[(k, m)] = Z
            rows.append(k)
            cols.append(m)
            wts.append(10.0)
    R = R_start.copy()
    if not rows:
        return R
    G = sp.coo_matrix((wts, (rows, cols)), shape=(K, K)).tocsr()
    G = G.maximum(G.T)
    T = csgraph.minimum_spanning_tree(G)
    T = T.maximum(T.T)
    order, pred = csgraph.breadth_first_order(T, root, directed=False, return_predecessors=True)
    for node in order[1:]:
        par = int(pred[node])
        if placed[node]:
            continue
        if (par, node) in rel:
            R[node] = R[par] @ rel[(par, node)]
        else:
            R[node] = R[par] @ rel[(node, par)].T
    return R


def _problem(
    pairs: list[PairMatch], Ks: Array, prior_edges: NDArray[np.int64], Z: Array, w: float
) -> BundleProblem:
    if pairs:
        fi = np.concatenate([np.full(p.n_inliers, p.i) for p in pairs])
        fj = np.concatenate([np.full(p.n_inliers, p.j) for p in pairs])
        bi = np.concatenate([p.bearings_i for p in pairs])
        bj = np.concatenate([p.bearings_j for p in pairs])
    else:
        fi = fj = np.zeros(0, dtype=np.int64)
        bi = bj = np.zeros((0, 3))
    f = 0.5 * (Ks[:, 0, 0] + Ks[:, 1, 1])
    scale = 0.5 * (f[fi] + f[fj])
    return BundleProblem(fi, fj, bi, bj, scale, prior_edges, Z, w)


def refine_rotations(
    images: Sequence[NDArray[np.uint8]] | NDArray[np.uint8],
    q_world_cam_init: ArrayLike,
    K_matrix: ArrayLike,
    options: RefineOptions | None = None,
    progress: Progress | None = None,
) -> RefineResult:
    """Refine every frame's orientation by aligning overlapping frames (rotation-only bundle adjustment).

    Args:
        images: (K, H, W, 3) uint8 RGB frames in time order, a list of (H_k, W_k, 3) frames, or a
            :class:`orientrack.io.FrameStream`; read once, in order, each frame's features kept and not the frame.
        q_world_cam_init: (K, 4) wxyz initial orientations (IMU, or identity / a rough guess).
        K_matrix: (3, 3) shared intrinsics or (K, 3, 3) per frame, pixels.
        options: tuning knobs.
        progress: called as progress(stage, fraction in [0, 1]).
    Returns:
        The refined orientations and diagnostics.
    """
    t0 = time.perf_counter()
    opt = RefineOptions() if options is None else options
    # Read once, below, keeping each frame's features only (a stream's frames are not kept); a generator is listed.
    imgs = images if hasattr(images, "__len__") else list(images)
    n = len(imgs)
    q0 = np.asarray(q_world_cam_init, dtype=float)
    if q0.shape != (n, 4):
        raise OrientrackError(f"expected q_world_cam_init of shape ({n}, 4) for {n} frames, got {q0.shape}")
    if opt.feature not in FEATURES:
        raise OrientrackError(f"expected options.feature in {FEATURES}, got {opt.feature!r}")
    if opt.init not in ("graph", "given"):
        raise OrientrackError(f"expected options.init 'graph' or 'given', got {opt.init!r}")
    if opt.prior_weight < 0:
        raise OrientrackError(f"expected options.prior_weight >= 0, got {opt.prior_weight}")
    if not 0 <= opt.anchor < max(n, 1):
        raise OrientrackError(f"expected options.anchor a frame index in 0..{n - 1}, got {opt.anchor}")
    if not np.all(np.isfinite(q0)) or not np.all(np.linalg.norm(q0, axis=1) > 1e-6):
        raise OrientrackError("expected finite, non-zero quaternions in q_world_cam_init")
    Ks = _as_intrinsics(K_matrix, n)
    R_init = quat.to_matrix(quat.normalize(q0))
    report = progress if progress is not None else (lambda stage, frac: None)
    rng = np.random.default_rng(opt.seed)

    feats, widths = [], []
    for k, im in enumerate(imgs):
        a = _check_image(im, k)
        feats.append(detect(a, opt.feature, opt.n_features, opt.max_side_px))
        widths.append(a.shape[1])
        report("features", (k + 1) / n)
    if len(feats) != n:
        raise OrientrackError(f"expected {n} frames, read {len(feats)}")

    if opt.loop_max_angle_deg is None:
        hfov = 2.0 * np.arctan2(0.5 * np.array(widths, dtype=float), Ks[:, 0, 0])
        loop_angle = float(np.median(hfov))
    else:
        loop_angle = np.deg2rad(opt.loop_max_angle_deg)

    if opt.prior_weight > 0 and n > 1:
        prior_edges = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)
        Z_prior = np.swapaxes(R_init[:-1], -1, -2) @ R_init[1:]
    else:
        prior_edges = np.zeros((0, 2), dtype=np.int64)
        Z_prior = np.zeros((0, 3, 3))

    tried: set[tuple[int, int]] = set()
    pairs: list[PairMatch] = []

    def try_pairs(cands: list[tuple[int, int]], stage: str) -> int:
        added = 0
        for c, (i, j) in enumerate(cands):
            tried.add((i, j))
            m = match_pair(
                feats[i], feats[j], Ks[i], Ks[j], i, j, opt.ransac_threshold_px, opt.min_inliers, opt.ratio,
                opt.max_matches_per_pair, rng, opt.verify_beta,
            )  # fmt: skip
            if m is not None:
                pairs.append(m)
                added += 1
            report(stage, (c + 1) / max(len(cands), 1))
        return added

    seq = [(i, j) for i in range(n) for j in range(i + 1, min(n, i + opt.max_pair_gap + 1))]
    try_pairs(seq, "match")
    if opt.loop_closures:
        try_pairs(
            _loop_candidates(R_init, tried, loop_angle, opt.max_pair_gap, opt.max_loops_per_frame), "loops"
        )

    def pair_rms(R_now: Array, ps: list[PairMatch]) -> Array:
        # Per pair, sqrt(mean over its matches of |r_m|²), from one residual evaluation of all of them (the
        # stacked problem keeps each pair's matches together, in order; every pair has 9 or more).
        if not ps:
            return np.zeros(0)
        empty = (prior_edges[:0], Z_prior[:0], 0.0)
        r = image_residuals(R_now, _problem(ps, Ks, *empty))[0].reshape(-1, 3)
        counts = np.array([p.n_inliers for p in ps])
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        return np.sqrt(np.add.reduceat(np.einsum("mi,mi->m", r, r), starts) / counts)

    def solve_round(
        R_start: Array, placed: NDArray[np.bool_]
    ) -> tuple[Array, list[float], NDArray[np.bool_]]:
        link_edges = [(p.i, p.j) for p in pairs] + [tuple(e) for e in prior_edges.tolist()]
        labels = _components(n, link_edges)
        in_pair = np.zeros(n, dtype=bool)
        counts = np.zeros(n)
        for p in pairs:
            in_pair[[p.i, p.j]] = True
            counts[[p.i, p.j]] += p.n_inliers
        if not in_pair.any():
            return R_start, [], np.zeros(n, dtype=bool)
        sizes = np.bincount(labels[in_pair], minlength=labels.max() + 1)
        if in_pair[opt.anchor] and sizes[labels[opt.anchor]] == sizes.max():
            anchor = opt.anchor
        else:
            anchor = int(np.argmax(np.where(labels == int(np.argmax(sizes)), counts, -1.0)))
        main = labels == labels[anchor]
        R_now = R_start
        if opt.init == "graph":
            keep = placed & main
            keep[anchor] = True
            R_base = R_init.copy()
            R_base[keep] = R_start[keep]
            R_now = _tree_init(R_base, keep, [p for p in pairs if main[p.i]], prior_edges, Z_prior, anchor)
        problem = _problem([p for p in pairs if main[p.i]], Ks, prior_edges, Z_prior, opt.prior_weight)
        free = main.copy()
        free[anchor] = False
        if opt.prior_weight == 0.0:
            free &= in_pair
        R_now, hist = solve_bundle(R_now, problem, free, opt.huber_px, opt.prior_huber_px, opt.max_iterations)
        return R_now, hist, main

    def solve_and_prune(
        R_start: Array, placed: NDArray[np.bool_]
    ) -> tuple[Array, list[float], NDArray[np.bool_]]:
        # A pair whose matches agree on a wrong rotation (repetitive facades) survives RANSAC but not the loop
        # consistency of the whole graph: drop pairs with a large residual after the solve and solve again.
        for _ in range(3):
            R_now, hist, main = solve_round(R_start, placed)
            used_now = [p for p in pairs if main[p.i]]
            if not used_now:
                return R_now, hist, main
            rms_now = pair_rms(R_now, used_now)
            bad = rms_now > max(opt.max_pair_rms_px, 3.0 * float(np.median(rms_now)))
            if not bad.any():
                return R_now, hist, main
            # Worst first, and never the last pair of a frame (that would only turn it into a rejected frame).
            degree = np.zeros(n, dtype=int)
            for p in used_now:
                degree[[p.i, p.j]] += 1
            drop = set()
            for t in np.argsort(-rms_now):
                p = used_now[int(t)]
                if bad[t] and degree[p.i] > 1 and degree[p.j] > 1:
                    drop.add(id(p))
                    degree[[p.i, p.j]] -= 1
            if not drop:
                return R_now, hist, main
            pairs[:] = [p for p in pairs if id(p) not in drop]
            placed = np.zeros(n, dtype=bool)
            R_start = R_init.copy()
        return solve_round(R_start, placed)

    R = R_init.copy()
    history: list[float] = []
    main = np.zeros(n, dtype=bool)
    for rnd in range(2):
        R, history, main = solve_and_prune(R, main if rnd else np.zeros(n, dtype=bool))
        report("adjust", (rnd + 1) / 2)
        if not opt.loop_closures or rnd == 1 or not main.any():
            break
        cands = _loop_candidates(R, tried, loop_angle, opt.max_pair_gap, opt.max_loops_per_frame)
        if try_pairs(cands, "loops") == 0:
            break

    in_pair = np.zeros(n, dtype=bool)
    used = [p for p in pairs if main[p.i]]
    for p in used:
        in_pair[[p.i, p.j]] = True
    rejected = np.flatnonzero(~(in_pair & main))
    rms = pair_rms(R, used)
    return RefineResult(
        q_world_cam=quat.canonical(quat.from_matrix(R)),
        pairs_used=np.array([(p.i, p.j) for p in used], dtype=np.int64).reshape(-1, 2),
        inlier_counts=np.array([p.n_inliers for p in used], dtype=np.int64),
        rejected_frames=rejected.astype(np.int64),
        cost_history=history,
        seconds=time.perf_counter() - t0,
        rms_px=rms,
    )
