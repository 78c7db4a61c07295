"""Feature detection, descriptor matching and rotation-only RANSAC between camera frames.

OpenCV (the ``refine`` extra) is imported lazily inside the functions that need it. Everything after
detection is plain NumPy: bearings, the two-point rotation model and its least-squares refit.

Camera model: optical frame z forward, x right, y down; pixel u right, v down; a bearing is the unit vector
``b = normalize(K^-1 [u, v, 1])``. A pure rotation between cameras maps bearings as ``b_j = R_cj_ci b_i``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack.errors import OrientrackError

Array = NDArray[np.float64]

FEATURES = ("orb", "sift")


def _cv2() -> Any:
    try:
        import cv2
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise OrientrackError(
            "expected OpenCV for image refinement (pip install 'orientrack[refine]', i.e. "
            "opencv-python-headless), got ImportError: " + str(exc)
        ) from exc
    return cv2


@dataclass(frozen=True)
class FrameFeatures:
    """Keypoints and descriptors of one frame.

    Attributes:
        uv_px: (n, 2) keypoint positions [u, v] in pixels of the full-resolution frame.
        descriptors: (n, d) uint8 (ORB) or float32 (SIFT) descriptors, or None when n == 0.
        feature: "orb" or "sift".
    """

    uv_px: Array
    descriptors: NDArray[Any] | None
    feature: str


@dataclass(frozen=True)
class PairMatch:
    """The rotation-only verified matches between frames i < j.

    Attributes:
        i, j: frame indices.
        R_cj_ci: (3, 3) RANSAC rotation mapping bearings of frame i to frame j.
        bearings_i, bearings_j: (m, 3) unit bearings of the inlier matches in each camera frame.
        n_matches: number of ratio-test matches before RANSAC.
    """

    i: int
    j: int
    R_cj_ci: Array
    bearings_i: Array
    bearings_j: Array
    n_matches: int

    @property
    def n_inliers(self) -> int:
        return int(self.bearings_i.shape[0])


def bearings_from_pixels(uv_px: ArrayLike, K_matrix: ArrayLike) -> Array:
    """Unit bearings of pixels: b = normalize(K^-1 [u, v, 1]).

    Args:
        uv_px: (..., 2) pixel positions [u right, v down].
        K_matrix: (3, 3) camera intrinsics.
    Returns:
        (..., 3) unit vectors in the optical camera frame (z forward, x right, y down).
    """
    uv = np.asarray(uv_px, dtype=float)
    K_inv = np.linalg.inv(np.asarray(K_matrix, dtype=float))
    hom = np.concatenate([uv, np.ones((*uv.shape[:-1], 1))], axis=-1)
    b = hom @ K_inv.T
    return b / np.linalg.norm(b, axis=-1, keepdims=True)


def detect(
    image: NDArray[np.uint8], feature: str = "orb", n_features: int = 2000, max_side_px: int = 1000
) -> FrameFeatures:
    """Detect keypoints and compute descriptors on one RGB frame.

    Frames larger than ``max_side_px`` are downscaled for detection; keypoints come back in full-resolution
    pixel coordinates (the pixel-centre convention x_small = (x + 0.5) s - 0.5 is inverted).

    Args:
        image: (H, W, 3) uint8 RGB.
        feature: "orb" or "sift".
        n_features: keypoint budget.
        max_side_px: longest side used for detection.
    Returns:
        The frame's features.
    """
    cv2 = _cv2()
    if feature not in FEATURES:
        raise OrientrackError(f"expected feature in {FEATURES}, got {feature!r}")
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise OrientrackError(f"expected (H, W, 3) uint8 RGB image, got {img.dtype} {img.shape}")
    gray = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    scale = min(1.0, max_side_px / max(gray.shape))
    if scale < 1.0:
        gray = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    if feature == "orb":
        det = cv2.ORB_create(nfeatures=n_features, scaleFactor=1.2, nlevels=8, edgeThreshold=15, patchSize=15)
    else:
        det = cv2.SIFT_create(nfeatures=n_features)
    kps, desc = det.detectAndCompute(gray, None)
    if not kps or desc is None:
        return FrameFeatures(np.zeros((0, 2)), None, feature)
    uv = np.array([kp.pt for kp in kps], dtype=float)
    if feature == "orb":
        # ORB reports level-l corners as x_l * s_l; the pixel-centre position is x_l * s_l + (s_l - 1) / 2.
        s_l = 1.2 ** np.array([kp.octave for kp in kps], dtype=float)
        uv += 0.5 * (s_l - 1.0)[:, None]
    uv = (uv + 0.5) / scale - 0.5
    return FrameFeatures(uv, desc, feature)


def match_descriptors(fa: FrameFeatures, fb: FrameFeatures, ratio: float = 0.8) -> NDArray[np.int64]:
    """Nearest-neighbour matches that pass Lowe's ratio test and are mutually unique.

    Args:
        fa, fb: features of two frames (same detector).
        ratio: best / second-best distance threshold.
    Returns:
        (m, 2) index pairs [index in fa, index in fb].
    """
    if fa.descriptors is None or fb.descriptors is None or len(fa.uv_px) < 2 or len(fb.uv_px) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    if fa.feature == "sift":
        idx = _ratio_matches_l2(fa.descriptors, fb.descriptors, ratio)
    else:
        cv2 = _cv2()
        knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(fa.descriptors, fb.descriptors, k=2)
        pairs = [
            (m[0].queryIdx, m[0].trainIdx)
            for m in knn
            if len(m) == 2 and m[0].distance < ratio * m[1].distance
        ]
        idx = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    if len(idx) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    # Keep only matches whose train index is hit once: duplicates are ambiguous on repetitive texture.
    _, inv, counts = np.unique(idx[:, 1], return_inverse=True, return_counts=True)
    return idx[counts[inv] == 1]


def _ratio_matches_l2(da: NDArray[Any], db: NDArray[Any], ratio: float) -> NDArray[np.int64]:
    """Brute-force L2 nearest and second-nearest neighbours of each row of da among the rows of db, by one
    matrix product (|a|² + |b|² - 2 a·b), and Lowe's ratio test on them: (m, 2) pairs [row of da, row of db].

    The same matches as OpenCV's BFMatcher(NORM_L2).knnMatch(k=2) with the test on distances (checked in the
    tests), about twice as fast on a few hundred SIFT descriptors, without a Python object per match.
    """
    a = np.asarray(da, dtype=np.float32)
    b = np.asarray(db, dtype=np.float32)
    d2 = a @ b.T
    d2 *= -2.0
    d2 += np.einsum("ij,ij->i", a, a)[:, None]
    d2 += np.einsum("ij,ij->i", b, b)[None, :]
    rows = np.arange(len(a))
    best = np.argmin(d2, axis=1)
    d_best = d2[rows, best].copy()
    d2[rows, best] = np.inf
    d_second = d2.min(axis=1)
    # Squared distances, so the ratio is squared; rounding can make a tiny d² negative: clip at zero.
    ok = np.maximum(d_best, 0.0) < (ratio * ratio) * np.maximum(d_second, 0.0)
    return np.stack([rows[ok], best[ok]], axis=1).astype(np.int64)


def fit_rotation(bearings_i: ArrayLike, bearings_j: ArrayLike, weights: ArrayLike | None = None) -> Array:
    """Least-squares rotation with b_j ≈ R b_i (Kabsch / orthogonal Procrustes via SVD).

    Args:
        bearings_i, bearings_j: (n, 3) unit vectors, n >= 2 non-parallel.
        weights: (n,) non-negative weights, default all ones.
    Returns:
        (3, 3) R_cj_ci.
    """
    bi = np.asarray(bearings_i, dtype=float)
    bj = np.asarray(bearings_j, dtype=float)
    w = np.ones(len(bi)) if weights is None else np.asarray(weights, dtype=float)
    M = (bj * w[:, None]).T @ bi
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _fit_rotation_batch(bi: Array, bj: Array) -> Array:
    # bi, bj: (T, 2, 3) minimal samples -> (T, 3, 3) rotations.
    M = np.einsum("tna,tnb->tab", bj, bi)
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[:, :, 2] *= d[:, None]
    return U @ Vt


def ransac_rotation(
    bearings_i: ArrayLike,
    bearings_j: ArrayLike,
    threshold_rad: float,
    n_iter: int = 500,
    rng: np.random.Generator | None = None,
) -> tuple[Array, NDArray[np.bool_]]:
    """Robust rotation-only model b_j = R b_i from two-point samples, refit on the inliers.

    Args:
        bearings_i, bearings_j: (n, 3) unit bearings of putative matches.
        threshold_rad: inlier threshold on the angle between R b_i and b_j.
        n_iter: maximum number of two-point hypotheses (fewer when the adaptive 99% bound is reached).
        rng: random generator (default seeded, so results are reproducible).
    Returns:
        (R_cj_ci (3, 3), inlier mask (n,)). With fewer than 2 matches, identity and an all-False mask.
    """
    bi = np.asarray(bearings_i, dtype=float)
    bj = np.asarray(bearings_j, dtype=float)
    n = len(bi)
    if n < 2:
        return np.eye(3), np.zeros(n, dtype=bool)
    rng = np.random.default_rng(0) if rng is None else rng
    cos_thr = np.cos(threshold_rad)
    best_count, R, inl = -1, np.eye(3), np.zeros(n, dtype=bool)
    needed, done, chunk = n_iter, 0, 32
    while done < min(needed, n_iter):
        a = rng.integers(0, n, chunk)
        b = (a + rng.integers(1, n, chunk)) % n
        samples = np.stack([a, b], axis=1)
        Rs = _fit_rotation_batch(bi[samples], bj[samples])
        scores = np.sum((bi @ np.swapaxes(Rs, -1, -2)) * bj, axis=-1) > cos_thr
        counts = scores.sum(axis=1)
        t = int(np.argmax(counts))
        if counts[t] > best_count:
            best_count, R, inl = int(counts[t]), Rs[t], scores[t]
            # Adaptive stopping (99% confidence of one all-inlier two-point sample).
            w = max(best_count / n, 1e-3)
            needed = int(np.ceil(np.log(0.01) / np.log(max(1.0 - w * w, 1e-12))))
        done += chunk
    for _ in range(3):
        if inl.sum() < 2:
            break
        R = fit_rotation(bi[inl], bj[inl])
        new = np.sum((bi @ R.T) * bj, axis=-1) > cos_thr
        if np.array_equal(new, inl):
            break
        inl = new
    return R, inl


def match_pair(
    fi: FrameFeatures,
    fj: FrameFeatures,
    K_i: ArrayLike,
    K_j: ArrayLike,
    i: int,
    j: int,
    threshold_px: float = 3.0,
    min_inliers: int = 15,
    ratio: float = 0.8,
    max_matches: int = 300,
    rng: np.random.Generator | None = None,
    verify_beta: float = 0.3,
) -> PairMatch | None:
    """Match two frames and verify them with the rotation-only model.

    A pair is accepted when it has at least ``min_inliers`` inliers and more than 8 + verify_beta × matches
    (the probabilistic verification of Brown & Lowe, IJCV 2007, sec. 3.2), so an unrelated frame is rejected.

    Args:
        fi, fj: features of frames i and j.
        K_i, K_j: (3, 3) intrinsics of frames i and j.
        i, j: frame indices, stored in the result.
        threshold_px: RANSAC inlier threshold in pixels (converted with frame i's focal length).
        min_inliers: minimum inlier count.
        ratio: Lowe ratio.
        max_matches: at most this many inliers are kept (evenly strided), to bound the adjustment size.
        rng: random generator for RANSAC.
        verify_beta: inlier fraction of the verification test (0.3 in Brown & Lowe).
    Returns:
        The verified match, or None.
    """
    idx = match_descriptors(fi, fj, ratio)
    if len(idx) < min_inliers:
        return None
    bi = bearings_from_pixels(fi.uv_px[idx[:, 0]], K_i)
    bj = bearings_from_pixels(fj.uv_px[idx[:, 1]], K_j)
    f_px = float(np.asarray(K_i, dtype=float)[0, 0])
    R, inl = ransac_rotation(bi, bj, threshold_px / f_px, rng=rng)
    n_inl = int(inl.sum())
    if n_inl < min_inliers or n_inl <= 8 + verify_beta * len(idx):
        return None
    bi, bj = bi[inl], bj[inl]
    if n_inl > max_matches:
        keep = np.linspace(0, n_inl - 1, max_matches).round().astype(int)
        bi, bj = bi[keep], bj[keep]
    return PairMatch(i, j, R, bi, bj, len(idx))


def focals_from_homography(H: ArrayLike) -> tuple[float, float]:
    """Focal lengths of a rotation-only homography H ~ K_j R K_i^{-1} with K = diag(f, f, 1).

    From the orthogonality and equal norm of the rows (f_i) and columns (f_j) of K_j^{-1} H K_i
    (Shum & Szeliski, "Construction of panoramic image mosaics with global and local alignment", IJCV 2000,
    sec. 4); of the two estimates each, the better conditioned positive one is used.

    Args:
        H: (3, 3) homography mapping frame-i pixels to frame-j pixels, both relative to the principal point.
    Returns:
        (f_i, f_j) in pixels; NaN where the homography does not determine it.
    """
    h = np.asarray(H, dtype=float)
    h = h / np.cbrt(np.linalg.det(h)) if abs(np.linalg.det(h)) > 0 else h

    def pick(cands: list[tuple[float, float]]) -> float:
        ok = [(abs(den), num / den) for num, den in cands if abs(den) > 1e-12 and num / den > 0]
        return float(np.sqrt(max(ok)[1])) if ok else float("nan")

    f_i = pick(
        [
            (-h[0, 2] * h[1, 2], h[0, 0] * h[1, 0] + h[0, 1] * h[1, 1]),
            (h[1, 2] ** 2 - h[0, 2] ** 2, h[0, 0] ** 2 + h[0, 1] ** 2 - h[1, 0] ** 2 - h[1, 1] ** 2),
        ]
    )
    f_j = pick(
        [
            (-(h[0, 0] * h[0, 1] + h[1, 0] * h[1, 1]), h[2, 0] * h[2, 1]),
            (h[0, 0] ** 2 + h[1, 0] ** 2 - h[0, 1] ** 2 - h[1, 1] ** 2, h[2, 1] ** 2 - h[2, 0] ** 2),
        ]
    )
    return f_i, f_j
