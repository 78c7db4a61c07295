"""Lens distortion: OpenCV's radial-tangential and fisheye models, and frames resampled to the pinhole camera the
stitcher uses.

A calibrated camera (``cv2.calibrateCamera``) comes as its intrinsics and distortion coefficients
(k1, k2, p1, p2, k3), in OpenCV's order and meaning: a point at normalised pinhole coordinates (x, y), r² = x² + y²,
is imaged at

    x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)
    y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y

and u = fx x_d + cx, v = fy y_d + cy (index-centred pixels, as :class:`~orientrack.panorama.camera.Camera`).
A fisheye (``cv2.fisheye``; ROS's and Kalibr's ``equidistant``, model ``"fisheye"``, coefficients k1-k4) images
the ray at angle θ = atan(r) off the axis at the distorted radius θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸):
x_d = (θ_d / r) x, y_d = (θ_d / r) y.
The stitcher, the splat and the refinement work with pinhole frames: :func:`undistort_frames` resamples each frame
(bilinearly, once) to the pinhole camera :func:`pinhole_for` chooses, the widest view of the same size whose every
pixel the lens saw, so no frame brings a black border into the blend. For a wide lens that view has a shorter
focal length than the lens (less resolution at the centre); the panorama instead resamples to
:func:`pinhole_canvas_for`'s larger frame at the lens's focal length, its pixels the lens did not see marked by
:func:`seen_by_lens` and weighing nothing in the blend.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack.errors import OrientrackError
from orientrack.panorama.camera import Camera, border_pixels
from orientrack.panorama.warp import load_cv2

Array = NDArray[np.float64]


MODELS = ("radtan", "fisheye")
"""Lens models: OpenCV's radial-tangential (k1, k2, p1, p2, k3) and fisheye (k1, k2, k3, k4)."""


def distortion_coefficients(values: Sequence[float] | ArrayLike, model: str = "radtan") -> Array:
    """A lens's distortion coefficients in OpenCV's order, the missing trailing ones zero.

    Args:
        values: 1 to 5 numbers (radtan: k1 k2 p1 p2 k3) or 1 to 4 (fisheye: k1 k2 k3 k4).
        model: "radtan" or "fisheye".
    Returns:
        (5,) float array (a fisheye's fifth is 0).
    Raises:
        OrientrackError: an unknown model, or not 1-5 (1-4) finite numbers.
    """
    if model not in MODELS:
        raise OrientrackError(f"expected a lens model in {MODELS}, got {model!r}")
    d = np.asarray(values, dtype=float).reshape(-1)
    if model == "fisheye" and d.size == 5 and d[4] == 0:
        d = d[:4]  # already padded (this function's own output)
    n, names = (5, "k1 [k2 [p1 [p2 [k3]]]]") if model == "radtan" else (4, "k1 [k2 [k3 [k4]]]")
    if not 1 <= d.size <= n or not np.all(np.isfinite(d)):
        raise OrientrackError(
            f"expected 1 to {n} finite {model} distortion coefficients {names} (OpenCV's order), got {values!r}"
        )
    return np.concatenate([d, np.zeros(5 - d.size)])


def _theta_d(th: Array, dist: Array) -> Array:
    """A fisheye's distorted radius θ_d of the off-axis angle θ (its coefficients k1-k4 in dist[:4])."""
    k1, k2, k3, k4, _ = dist
    th2 = th * th
    return th * (1.0 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))


def _theta_d_slope(th: Array, dist: Array) -> Array:
    """dθ_d/dθ of a fisheye."""
    k1, k2, k3, k4, _ = dist
    th2 = th * th
    return 1.0 + th2 * (3.0 * k1 + th2 * (5.0 * k2 + th2 * (7.0 * k3 + th2 * 9.0 * k4)))


def _ratio(num: Array, den: Array, at_zero: float) -> Array:
    """num / den, and ``at_zero`` where den is 0 (the axis: a radius over a radius)."""
    return np.where(den > 1e-12, num / np.where(den > 1e-12, den, 1.0), at_zero)


def distort(x: ArrayLike, y: ArrayLike, dist: ArrayLike, model: str = "radtan") -> tuple[Array, Array]:
    """Normalised pinhole coordinates to where the lens images them (the models above).

    Args:
        x, y: (...,) normalised coordinates (X/Z, Y/Z).
        dist: coefficients (:func:`distortion_coefficients`).
        model: "radtan" or "fisheye".
    Returns:
        x_d, y_d: (...,) distorted normalised coordinates.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if model == "fisheye":
        r = np.hypot(x, y)
        scale = _ratio(_theta_d(np.arctan(r), distortion_coefficients(dist, model)), r, 1.0)
        return x * scale, y * scale
    k1, k2, p1, p2, k3 = distortion_coefficients(dist, model)
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (
        x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    )


def _fisheye_angle(x_d: Array, y_d: Array, dist: Array, iterations: int = 20) -> Array:
    """The off-axis angle θ of the ray a fisheye images at (x_d, y_d): θ_d(θ) = |(x_d, y_d)| by Newton's method."""
    th_d = np.hypot(x_d, y_d)
    th = th_d.copy()
    for _ in range(int(iterations)):
        th = th - (_theta_d(th, dist) - th_d) / _theta_d_slope(th, dist)
    return th


def undistort(
    x_d: ArrayLike, y_d: ArrayLike, dist: ArrayLike, iterations: int = 20, model: str = "radtan"
) -> tuple[Array, Array]:
    """The inverse of :func:`distort`: by fixed-point iteration (radtan, as OpenCV's undistortPoints) or Newton's
    method on the angle (fisheye).

    Args:
        x_d, y_d: (...,) distorted normalised coordinates.
        dist: coefficients.
        iterations: steps.
        model: "radtan" or "fisheye".
    Returns:
        x, y: (...,) normalised pinhole coordinates (a fisheye ray at 90° or more off the axis has none: inf/NaN).
    """
    xd, yd = np.asarray(x_d, dtype=float), np.asarray(y_d, dtype=float)
    if model == "fisheye":
        th = _fisheye_angle(xd, yd, distortion_coefficients(dist, model), iterations)
        th_d = np.hypot(xd, yd)
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = _ratio(np.tan(th), th_d, 1.0)
        return xd * scale, yd * scale
    k1, k2, p1, p2, k3 = distortion_coefficients(dist, model)
    x, y = xd.copy(), yd.copy()
    for _ in range(int(iterations)):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        x = (xd - 2.0 * p1 * x * y - p2 * (r2 + 2.0 * x * x)) / radial
        y = (yd - p1 * (r2 + 2.0 * y * y) - 2.0 * p2 * x * y) / radial
    return x, y


def _source_pixels(camera: Camera, dist: Array, pinhole: Camera, uv: Array, model: str = "radtan") -> Array:
    """Where in the distorted frame of ``camera`` the pinhole camera's pixels uv (..., 2) are seen: (..., 2)."""
    x = (uv[..., 0] - pinhole.cx) / pinhole.fx
    y = (uv[..., 1] - pinhole.cy) / pinhole.fy
    xd, yd = distort(x, y, dist, model)
    return np.stack([camera.fx * xd + camera.cx, camera.fy * yd + camera.cy], axis=-1)


def _inside(camera: Camera, uv: Array) -> bool:
    u, v = uv[..., 0], uv[..., 1]
    w, h = camera.width, camera.height
    return bool(np.all((u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5) & np.isfinite(u)))


def pinhole_for(camera: Camera, dist: ArrayLike, n_per_edge: int = 256, model: str = "radtan") -> Camera:
    """The pinhole camera the frames of a distorted camera are resampled to: the same size and principal point,
    the focal lengths scaled by the smallest factor that keeps its whole border inside the lens's frame.

    Barrel distortion (k1 < 0, and a fisheye) images the edges closer to the centre: the pinhole view can be wider
    than the focal length says (a factor below 1). Pincushion needs a factor above 1, else the corners would be
    black. A fisheye's view beyond what a pinhole of the frame's size can hold is given up.

    Args:
        camera: the calibrated camera (its intrinsics).
        dist: distortion coefficients.
        n_per_edge: border points tested per edge.
        model: "radtan" or "fisheye".
    Returns:
        Camera, pinhole.
    Raises:
        OrientrackError: no factor in [1/8, 8] keeps the border inside (coefficients far outside a real lens's).
    """
    d = distortion_coefficients(dist, model)
    border = border_pixels(camera, n_per_edge)
    fold = _fold(d, model)

    def fits(scale: float) -> bool:
        pin = replace(camera, fx=camera.fx * scale, fy=camera.fy * scale)
        r = np.hypot((border[:, 0] - pin.cx) / pin.fx, (border[:, 1] - pin.cy) / pin.fy)
        reach = np.arctan(r) if model == "fisheye" else r
        return bool(reach.max() < fold) and _inside(camera, _source_pixels(camera, d, pin, border, model))

    lo, hi = 0.125, 8.0
    if not fits(hi):
        raise OrientrackError(
            f"expected {model} distortion coefficients of a real lens, got {d.tolist()}: no pinhole view of the "
            f"{camera.width}x{camera.height} frame lies inside what the lens images"
        )
    if fits(lo):
        hi = lo
    for _ in range(40):  # fits() is monotone in the scale for any lens a calibration returns: bisect
        if hi - lo < 1e-6:
            break
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    return replace(camera, fx=camera.fx * hi, fy=camera.fy * hi)


def pinhole_canvas_for(
    camera: Camera, dist: ArrayLike, model: str = "radtan", max_scale: float = 2.0, n_per_edge: int = 256
) -> Camera:
    """A pinhole camera that holds the lens's whole view: its focal lengths (the same density at the centre),
    its size and principal point those of the bounding box of the frame's border seen through the lens, each side
    at most ``max_scale`` times the frame's own from the principal point (a fisheye's rim toward 90° would need an
    unbounded one). Its pixels outside what the lens saw are :func:`seen_by_lens`'s False.

    Args:
        camera: the calibrated camera.
        dist: distortion coefficients.
        model: "radtan" or "fisheye".
        max_scale: bound on each side's extent, in the frame's extents from its principal point.
        n_per_edge: border points per edge.
    Returns:
        Camera, pinhole, with ``fx, fy`` of ``camera``.
    """
    d = distortion_coefficients(dist, model)
    border = border_pixels(camera, n_per_edge)
    x, y = undistort(
        (border[:, 0] - camera.cx) / camera.fx, (border[:, 1] - camera.cy) / camera.fy, d, model=model
    )
    fold = _fold(d, model)
    r = np.hypot(x, y)
    ok = np.isfinite(r) & ((np.arctan(r) if model == "fisheye" else r) < fold)
    left, right = camera.cx + 0.5, camera.width - 0.5 - camera.cx  # the frame's extents from its centre, px
    top, bottom = camera.cy + 0.5, camera.height - 0.5 - camera.cy
    if ok.any():
        xs, ys = x[ok] * camera.fx, y[ok] * camera.fy
        left, right = max(left, -xs.min()), max(right, xs.max())
        top, bottom = max(top, -ys.min()), max(bottom, ys.max())
    m = float(max_scale)
    left = min(left, m * (camera.cx + 0.5))
    right = min(right, m * (camera.width - 0.5 - camera.cx))
    top = min(top, m * (camera.cy + 0.5))
    bottom = min(bottom, m * (camera.height - 0.5 - camera.cy))
    width, height = math.ceil(left + right), math.ceil(top + bottom)
    return Camera(width, height, camera.fx, camera.fy, left - 0.5, top - 0.5)


def seen_by_lens(
    camera: Camera, dist: ArrayLike, pinhole: Camera, model: str = "radtan"
) -> NDArray[np.bool_]:
    """Which pixels of a pinhole camera (:func:`pinhole_canvas_for`) the lens of ``camera`` saw: those whose ray
    is imaged inside its frame, short of where the model folds back.

    Args:
        camera: the calibrated camera.
        dist: distortion coefficients.
        pinhole: the pinhole camera (same orientation and optical axis).
        model: "radtan" or "fisheye".
    Returns:
        (pinhole.height, pinhole.width) bool.
    """
    d = distortion_coefficients(dist, model)
    v, u = np.mgrid[0 : pinhole.height, 0 : pinhole.width].astype(float)
    src = _source_pixels(camera, d, pinhole, np.stack([u, v], axis=-1), model)
    r = np.hypot((u - pinhole.cx) / pinhole.fx, (v - pinhole.cy) / pinhole.fy)
    su, sv = src[..., 0], src[..., 1]
    inside = (su >= -0.5) & (su <= camera.width - 0.5) & (sv >= -0.5) & (sv <= camera.height - 0.5)
    return inside & ((np.arctan(r) if model == "fisheye" else r) < _fold(d, model))


def _fold(dist: Array, model: str) -> float:
    """Where the model stops growing outward (its radial map's slope reaches 0): beyond it the model folds back
    over the image, which no lens does, so no pinhole pixel may lie there. Radtan: a normalised radius; fisheye:
    an off-axis angle, below 90° (inf / π/2: never)."""
    if model == "fisheye":
        x, limit = np.linspace(0.0, np.pi / 2, 20001)[1:], np.pi / 2
        slope = _theta_d_slope(x, dist)
    else:
        k1, k2, _, _, k3 = dist
        x, limit = np.linspace(0.0, 10.0, 20001)[1:], np.inf
        x2 = x * x
        slope = 1.0 + x2 * (3.0 * k1 + x2 * (5.0 * k2 + x2 * 7.0 * k3))
    bad = np.flatnonzero(slope <= 0.0)
    return float(x[bad[0]]) if len(bad) else limit


def undistort_frames(
    images: NDArray[np.uint8], camera: Camera, dist: ArrayLike, model: str = "radtan"
) -> tuple[NDArray[np.uint8], Camera]:
    """Frames of a distorted camera resampled (bilinearly) to its pinhole camera (:func:`pinhole_for`).

    Args:
        images: (K, H, W, 3) uint8 frames of ``camera``.
        camera: the calibrated camera.
        dist: distortion coefficients (OpenCV's order).
        model: "radtan" or "fisheye".
    Returns:
        ((K, H, W, 3) uint8 pinhole frames, the pinhole camera).
    """
    imgs = np.asarray(images)
    if imgs.ndim != 4 or imgs.shape[1:] != (camera.height, camera.width, 3) or imgs.dtype != np.uint8:
        raise OrientrackError(
            f"expected frames as uint8 (K, {camera.height}, {camera.width}, 3) to match the camera, got "
            f"{imgs.dtype} {imgs.shape}"
        )
    undistort, pinhole = frame_undistorter(camera, dist, model)
    out = np.empty_like(imgs)
    for k, img in enumerate(imgs):
        out[k] = undistort(img)
    return out, pinhole


def frame_undistorter(
    camera: Camera, dist: ArrayLike, model: str = "radtan", pinhole: Camera | None = None
) -> tuple[Callable[[NDArray[np.uint8]], NDArray[np.uint8]], Camera]:
    """What :func:`undistort_frames` does to each frame, as a function of one frame (its maps computed once).

    Args:
        camera: the calibrated camera.
        dist: distortion coefficients (OpenCV's order).
        model: "radtan" or "fisheye".
        pinhole: the pinhole camera to resample to (default :func:`pinhole_for`'s; or
            :func:`pinhole_canvas_for`'s, whose pixels the lens did not see take the frame's nearest edge pixel).
    Returns:
        (function of an (H, W, 3) uint8 frame of ``camera`` returning its pinhole frame, the pinhole camera).
    """
    d = distortion_coefficients(dist, model)
    if pinhole is None:
        pinhole = pinhole_for(camera, d, model=model)
    v, u = np.mgrid[0 : pinhole.height, 0 : pinhole.width].astype(float)
    src = _source_pixels(camera, d, pinhole, np.stack([u, v], axis=-1), model)
    map_u, map_v = src[..., 0].astype(np.float32), src[..., 1].astype(np.float32)
    cv2 = load_cv2("auto")

    def undistort(img: NDArray[np.uint8]) -> NDArray[np.uint8]:
        if cv2 is not None:
            return cv2.remap(img, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return _bilinear(img, map_u, map_v)

    return undistort, pinhole


def _bilinear(img: NDArray[np.uint8], u: NDArray[np.float32], v: NDArray[np.float32]) -> NDArray[np.uint8]:
    """Bilinear samples of an (H, W, 3) image at (u, v) (coordinates clamped into it), rounded to uint8."""
    h, w = img.shape[:2]
    uu, vv = np.clip(u, 0.0, w - 1.0), np.clip(v, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(uu), max(w - 2, 0)).astype(np.int64)
    y0 = np.minimum(np.floor(vv), max(h - 2, 0)).astype(np.int64)
    ax, ay = (uu - x0)[..., None], (vv - y0)[..., None]
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    f = img.astype(np.float32)
    top = f[y0, x0] * (1 - ax) + f[y0, x1] * ax
    bottom = f[y1, x0] * (1 - ax) + f[y1, x1] * ax
    return np.clip(np.rint(top * (1 - ay) + bottom * ay), 0, 255).astype(np.uint8)


def distorted_bearings(camera: Camera, dist: ArrayLike, model: str = "radtan") -> Array:
    """Unit bearing (optical frame) of every pixel centre of a distorted camera: what each pixel sees.

    Args:
        camera: the calibrated camera.
        dist: distortion coefficients.
        model: "radtan" or "fisheye" (whose pixels may see 90° or more off the axis).
    Returns:
        (H, W, 3) unit vectors (z forward, x right, y down).
    """
    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(float)
    xd, yd = (u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy
    if model == "fisheye":
        th = _fisheye_angle(xd, yd, distortion_coefficients(dist, model))
        th_d = np.hypot(xd, yd)
        s = _ratio(np.sin(th), th_d, 0.0)
        return np.stack([xd * s, yd * s, np.cos(th)], axis=-1)
    x, y = undistort(xd, yd, dist)
    b = np.stack([x, y, np.ones_like(x)], axis=-1)
    return b / np.linalg.norm(b, axis=-1, keepdims=True)
