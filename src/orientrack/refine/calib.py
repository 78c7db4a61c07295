"""Focal-length self-calibration for rotating cameras of unknown field of view (e.g. photo sets, weir_*).

Pairs are verified with a RANSAC homography (rotation-only cameras are related by H ~ K_j R K_i^{-1}),
focal lengths are initialised from the homographies (:func:`focals_from_homography`), and then rotations and
per-frame focal lengths are fitted jointly to the bearing residuals of all inliers with a robust
least-squares solve (a small problem: use it on up to a few dozen frames, then pass the focal lengths to
:func:`orientrack.refine.refine_rotations`). Principal points are at the image centres, pixels square.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize as so
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
from numpy.typing import NDArray

from orientrack import so3
from orientrack.refine.features import _cv2, detect, fit_rotation, focals_from_homography, match_descriptors

Array = NDArray[np.float64]


def _bearings(xy: Array, f: Array) -> Array:
    p = np.concatenate([xy, f[:, None]], axis=1)
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def estimate_focals(
    images: list[NDArray[np.uint8]] | NDArray[np.uint8],
    feature: str = "sift",
    max_pair_gap: int | None = None,
    min_inliers: int = 30,
    ratio: float = 0.75,
    max_side_px: int = 1000,
    f_default_px: float | None = None,
) -> Array:
    """Per-frame focal lengths of a rotating camera from overlapping frames.

    Args:
        images: K frames (H_k, W_k, 3) uint8 RGB.
        feature: "orb" or "sift".
        max_pair_gap: only pairs with |i - j| <= gap are tried; None tries all pairs.
        min_inliers: homography inliers needed to use a pair (plus the Brown & Lowe test).
        ratio: Lowe ratio.
        max_side_px: detection size (see :func:`orientrack.refine.detect`).
        f_default_px: starting focal where no homography gives one; default the image diagonal.
    Returns:
        (K,) focal lengths in pixels of the full-size frames; NaN for frames without a verified pair.
    """
    cv2 = _cv2()
    imgs = list(images)
    n = len(imgs)
    feats = [detect(im, feature, 2000, max_side_px) for im in imgs]
    centres = [np.array([0.5 * (im.shape[1] - 1), 0.5 * (im.shape[0] - 1)]) for im in imgs]
    links: list[tuple[int, int, Array, Array]] = []
    f_est: list[list[float]] = [[] for _ in imgs]
    for i in range(n):
        for j in range(i + 1, n if max_pair_gap is None else min(n, i + max_pair_gap + 1)):
            idx = match_descriptors(feats[i], feats[j], ratio)
            if len(idx) < min_inliers:
                continue
            pi = feats[i].uv_px[idx[:, 0]] - centres[i]
            pj = feats[j].uv_px[idx[:, 1]] - centres[j]
            H, mask = cv2.findHomography(pi.astype(np.float32), pj.astype(np.float32), cv2.RANSAC, 3.0)
            if H is None:
                continue
            m = mask.ravel().astype(bool)
            if m.sum() < min_inliers or m.sum() <= 8 + 0.3 * len(idx):
                continue
            links.append((i, j, pi[m], pj[m]))
            fi, fj = focals_from_homography(H)
            f_est[i] += [fi] if np.isfinite(fi) else []
            f_est[j] += [fj] if np.isfinite(fj) else []
    out = np.full(n, np.nan)
    if not links:
        return out
    # The largest connected group of frames is calibrated; the others stay NaN.
    e = np.array([(i, j) for i, j, _, _ in links])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, labels = csgraph.connected_components(A, directed=False)
    in_link = np.zeros(n, dtype=bool)
    in_link[e.ravel()] = True
    main_label = np.bincount(labels[in_link]).argmax()
    frames = np.flatnonzero((labels == main_label) & in_link)
    links = [lk for lk in links if labels[lk[0]] == main_label]
    diag = np.array([np.hypot(*im.shape[:2]) for im in imgs])
    f0 = np.array(
        [
            float(np.median(f_est[k])) if f_est[k] else (f_default_px if f_default_px else diag[k])
            for k in range(n)
        ]
    )
    # Rotations from a spanning tree of the pairwise Kabsch fits at the initial focal lengths.
    rel = {}
    for i, j, pi, pj in links:
        rel[(i, j)] = fit_rotation(
            _bearings(pi, np.full(len(pi), f0[i])), _bearings(pj, np.full(len(pj), f0[j]))
        )
    T = csgraph.minimum_spanning_tree(
        sp.coo_matrix(
            ([1.0 / len(lk[2]) for lk in links], ([lk[0] for lk in links], [lk[1] for lk in links])),
            shape=(n, n),
        ).tocsr()
    )
    order, pred = csgraph.breadth_first_order(T, frames[0], directed=False, return_predecessors=True)
    R0 = np.repeat(np.eye(3)[None], n, axis=0)
    for node in order[1:]:
        par = int(pred[node])
        # R_world_cj = R_world_ci R_cj_ci^T.
        R0[node] = R0[par] @ rel[(par, node)].T if (par, node) in rel else R0[par] @ rel[(node, par)]
    pos = {int(k): t for t, k in enumerate(frames)}
    n_f = len(frames)
    scale = float(np.median(f0[frames]))

    def unpack(x: Array) -> tuple[Array, Array]:
        rot = np.vstack([np.zeros(3), x[: 3 * (n_f - 1)].reshape(-1, 3)])
        R = R0[frames] @ so3.exp(rot)
        f = f0[frames] * np.exp(x[3 * (n_f - 1) :])
        return R, f

    def residuals(x: Array) -> Array:
        R, f = unpack(x)
        res = []
        for i, j, pi, pj in links:
            a, b = pos[i], pos[j]
            wi = _bearings(pi, np.full(len(pi), f[a])) @ R[a].T
            wj = _bearings(pj, np.full(len(pj), f[b])) @ R[b].T
            res.append((scale * (wi - wj)).ravel())
        return np.concatenate(res)

    x0 = np.zeros(3 * (n_f - 1) + n_f)
    sol = so.least_squares(residuals, x0, loss="huber", f_scale=2.0, x_scale="jac", max_nfev=200)
    out[frames] = unpack(sol.x)[1]
    return out
