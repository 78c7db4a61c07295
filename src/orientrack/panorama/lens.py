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
focal length than the lens (less resolution at the centre) and leaves out what lies past it; the panorama instead
samples the frames as they are, through the lens (:func:`lens_view`, :func:`project_lens`): one resampling, at
the lens's own resolution, and a fisheye's whole view, past 90 degrees too.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack.errors import OrientrackError
from orientrack.panorama.camera import Camera, bearings_from_pixels, border_pixels, pixel_bearings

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
    return _newton_polish(x, y, xd, yd, (k1, k2, p1, p2, k3))


def _newton_polish(
    x: Array, y: Array, xd: Array, yd: Array, dist: tuple[float, ...], steps: int = 8
) -> tuple[Array, Array]:
    """Newton steps on distort(x, y) = (x_d, y_d) from the fixed-point iterate, kept per point where they lower the
    residual: with strong distortion far off the axis (a wide lens's corners) the fixed point can settle on a point
    that is no solution."""
    k1, k2, p1, p2, k3 = dist

    def residual(x: Array, y: Array) -> tuple[Array, Array]:
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        return (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd,
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd,
        )

    ex, ey = residual(x, y)
    nx, ny = x.copy(), y.copy()
    for _ in range(steps):
        r2 = nx * nx + ny * ny
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        d_radial = 2.0 * (k1 + r2 * (2.0 * k2 + r2 * 3.0 * k3))  # d radial / d r2, times 2
        fx_, fy_ = residual(nx, ny)
        a = radial + nx * nx * d_radial + 2.0 * p1 * ny + 6.0 * p2 * nx  # d f_x / d x
        b = nx * ny * d_radial + 2.0 * p1 * nx + 2.0 * p2 * ny  # d f_x / d y (= d f_y / d x)
        c = radial + ny * ny * d_radial + 6.0 * p1 * ny + 2.0 * p2 * nx  # d f_y / d y
        det = a * c - b * b
        det = np.where(np.abs(det) > 1e-12, det, 1e-12)
        nx, ny = nx - (c * fx_ - b * fy_) / det, ny - (a * fy_ - b * fx_) / det
    gx, gy = residual(nx, ny)
    better = np.isfinite(gx) & np.isfinite(gy) & (gx * gx + gy * gy < ex * ex + ey * ey)
    return np.where(better, nx, x), np.where(better, ny, y)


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
    camera: Camera, dist: ArrayLike, model: str = "radtan"
) -> tuple[Callable[[NDArray[np.uint8]], NDArray[np.uint8]], Camera]:
    """What :func:`undistort_frames` does to each frame, as a function of one frame (its maps computed once).

    Args:
        camera: the calibrated camera.
        dist: distortion coefficients (OpenCV's order).
        model: "radtan" or "fisheye".
    Returns:
        (function of an (H, W, 3) uint8 frame of ``camera`` returning its pinhole frame, the pinhole camera).
    """
    d = distortion_coefficients(dist, model)
    pinhole = pinhole_for(camera, d, model=model)
    v, u = np.mgrid[0 : pinhole.height, 0 : pinhole.width].astype(float)
    src = _source_pixels(camera, d, pinhole, np.stack([u, v], axis=-1), model)
    map_u, map_v = src[..., 0].astype(np.float32), src[..., 1].astype(np.float32)
    from orientrack.panorama.warp import load_cv2  # here: the warp imports this module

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


def distorted_bearings(
    camera: Camera, dist: ArrayLike, model: str = "radtan", uv: ArrayLike | None = None
) -> Array:
    """Unit bearing (optical frame) of every pixel centre of a distorted camera: what each pixel sees.

    Args:
        camera: the calibrated camera.
        dist: distortion coefficients.
        model: "radtan" or "fisheye" (whose pixels may see 90° or more off the axis).
        uv: optional (..., 2) pixel positions to take instead of every pixel centre.
    Returns:
        (H, W, 3) unit vectors (z forward, x right, y down); (..., 3) for ``uv``.
    """
    if uv is None:
        v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(float)
    else:
        pts = np.asarray(uv, dtype=float)
        u, v = pts[..., 0], pts[..., 1]
    xd, yd = (u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy
    if model == "fisheye":
        th = _fisheye_angle(xd, yd, distortion_coefficients(dist, model))
        th_d = np.hypot(xd, yd)
        s = _ratio(np.sin(th), th_d, 0.0)
        return np.stack([xd * s, yd * s, np.cos(th)], axis=-1)
    x, y = undistort(xd, yd, dist)
    b = np.stack([x, y, np.ones_like(x)], axis=-1)
    return b / np.linalg.norm(b, axis=-1, keepdims=True)


@dataclass(frozen=True)
class LensView:
    """A distorted camera as the backward warp samples it directly (:func:`lens_view`): no resampled frames.

    Attributes:
        camera: the calibrated camera (its intrinsics; the frames are its own, distorted).
        dist: (5,) distortion coefficients (:func:`distortion_coefficients`).
        model: "radtan" or "fisheye".
        theta_max_rad: off-axis angle beyond which a direction is not imaged (short of where the model folds back;
            a fisheye may see past 90°).
        px_per_rad: the most frame pixels per radian anywhere in the frame (the warp's margins).
    """

    camera: Camera
    dist: Array
    model: str
    theta_max_rad: float
    px_per_rad: float


def lens_view(camera: Camera, dist: ArrayLike, model: str = "radtan") -> LensView:
    """The :class:`LensView` of a calibrated camera.

    Args:
        camera: the calibrated camera.
        dist: distortion coefficients (OpenCV's order).
        model: "radtan" or "fisheye".
    Returns:
        LensView.
    """
    d = distortion_coefficients(dist, model)
    border = border_pixels(camera, 64)
    if model == "fisheye":
        x = np.linspace(0.0, np.pi, 40001)[1:]
        bad = np.flatnonzero(_theta_d_slope(x, d) <= 0.0)
        fold = float(x[bad[0]]) if len(bad) else np.pi
        reach = float(_theta_d(np.array(fold), d))
    else:  # a pinhole's rays reach 90 degrees at most: short of it, so tan stays finite
        fold = min(float(np.arctan(_fold(d, model))), np.pi / 2 - 0.01)
        r = np.tan(fold)
        reach = float(r * (1.0 + r * r * (d[0] + r * r * (d[1] + r * r * d[4]))))
    corner = float(
        np.hypot((border[:, 0] - camera.cx) / camera.fx, (border[:, 1] - camera.cy) / camera.fy).max()
    )
    if not corner < 0.999 * reach:  # the model cannot image the frame's edge: its rays there would be guesses
        raise OrientrackError(
            f"expected {model} distortion coefficients of a real lens, got {d.tolist()}: the "
            f"{camera.width}x{camera.height} frame reaches {corner:.3f} (normalised) from its centre, past the "
            f"{reach:.3f} the model images before it folds back"
        )
    b = distorted_bearings(camera, d, model, border)
    theta_frame = float(np.arccos(np.clip(b[:, 2], -1.0, 1.0)).max())
    theta_max = min(fold, theta_frame + 0.1, np.pi - 1e-3)
    # Pixels per radian: the displacement of a pixel's image when its ray turns by a small angle, over the frame.
    v, u = np.mgrid[0 : camera.height : 8, 0 : camera.width : 8].astype(float)
    pts = np.concatenate([np.stack([u.ravel(), v.ravel()], axis=1), border])
    rays = distorted_bearings(camera, d, model, pts)
    view = LensView(camera, d, model, theta_max, 1.0)
    u0, v0, _ = project_lens(view, *rays.T)
    eps, rate = 1e-4, 0.0
    for axis in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        t = np.cross(rays, axis)
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
        u1, v1, ok = project_lens(view, *(rays + eps * t).T)
        step = np.hypot(u1 - u0, v1 - v0)[ok > 0] / eps
        rate = max(rate, float(step.max()) if step.size else 0.0)
    return replace(view, px_per_rad=max(rate, float(max(camera.fx, camera.fy))))


def view_bearings(
    camera: Camera, view: LensView | None, uv: ArrayLike | None = None, dtype: type = np.float64
) -> NDArray:
    """Unit bearings (optical frame) of a camera's pixels: through its lens if ``view`` is given, else the pinhole's.

    Args:
        camera: the camera.
        view: its :class:`LensView`, or None for a pinhole camera.
        uv: optional (..., 2) pixel positions (default every pixel centre).
        dtype: of the result.
    Returns:
        (H, W, 3), or (..., 3) for ``uv``.
    """
    if view is None:
        if uv is None:
            return pixel_bearings(camera, dtype)
        return bearings_from_pixels(camera, uv).astype(dtype, copy=False)
    return distorted_bearings(camera, view.dist, view.model, uv).astype(dtype, copy=False)


_ANTIPODE_RAD = 0.1
"""How close to the direction opposite the optical axis :func:`project_lens` maps no pixel (its azimuth turns too
fast there for a map interpolated between nodes)."""


def project_lens(
    view: LensView, X: ArrayLike, Y: ArrayLike, Z: ArrayLike
) -> tuple[NDArray, NDArray, NDArray]:  # noqa: N803
    """Pixels of a lens's frame where camera-frame directions are imaged.

    Up to ``theta_max_rad`` off the axis the lens model itself; beyond, where nothing is imaged, its image radius
    grows on linearly in the angle (the model's slope there), so the map stays smooth and far outside the frame
    (the warp interpolates it between coarse nodes) up to near the direction opposite the axis.

    Args:
        view: the lens.
        X, Y, Z: (...,) direction components in the optical frame (any length).
    Returns:
        (u, v, margin): (...,) float32 index-centred pixel coordinates (-1e5 near the opposite direction) and
        π - 0.1 - θ, where the map is defined (positive), as a pinhole's Z is in front of it.
    """
    X, Y, Z = (np.asarray(c, dtype=np.float32) for c in (X, Y, Z))  # float32: 1e-7 rad, far below a pixel
    r = np.sqrt(X * X + Y * Y)
    theta = np.arctan2(r, Z)
    t_max = view.theta_max_rad
    th = np.minimum(theta, np.float32(t_max))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_r = np.where(r > 1e-12, np.float32(1.0) / r, np.float32(0.0))
    if view.model == "fisheye":
        rd = _theta_d(th, view.dist.astype(np.float32))  # the image radius, normalised
        slope = float(_theta_d_slope(np.array(t_max), view.dist))
        rd_max = float(_theta_d(np.array(t_max), view.dist))
        s_ = rd * inv_r
        xd, yd = X * s_, Y * s_
        xd = np.where(r > 1e-12, xd, np.float32(0.0))
        yd = np.where(r > 1e-12, yd, np.float32(0.0))
    else:
        rn = np.tan(th) * inv_r  # pinhole x = X / Z = tan θ cos(az)
        xd, yd = distort(X * rn, Y * rn, view.dist, "radtan")
        xd, yd = xd.astype(np.float32), yd.astype(np.float32)
        h = 1e-6
        rd_lo, rd_hi = (
            float(np.hypot(*distort(np.tan(a), 0.0, view.dist, "radtan"))) for a in (t_max - h, t_max)
        )
        slope, rd_max = (rd_hi - rd_lo) / h, rd_hi
    beyond = theta > np.float32(t_max)
    if beyond.any():
        k = np.float32(max(slope, rd_max / max(t_max, 1e-6)) / max(rd_max, 1e-12))
        grow = np.where(beyond, np.float32(1.0) + k * (theta - np.float32(t_max)), np.float32(1.0))
        xd, yd = xd * grow, yd * grow
    margin = np.float32(np.pi - _ANTIPODE_RAD) - theta
    ok = margin > 0
    cam = view.camera
    u = np.where(ok, np.float32(cam.fx) * xd + np.float32(cam.cx), np.float32(-1.0e5))
    v = np.where(ok, np.float32(cam.fy) * yd + np.float32(cam.cy), np.float32(-1.0e5))
    return u.astype(np.float32, copy=False), v.astype(np.float32, copy=False), margin
