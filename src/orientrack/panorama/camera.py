"""Pinhole camera model: intrinsics from a field of view, per-pixel bearings, projection.

Conventions (see :mod:`orientrack.conventions`): the optical frame has z forward along the optical axis,
x right and y down. Pixel coordinates are index-centred: pixel column ``i`` has its centre at ``u = i``
(u to the right, v down), so the default principal point of a W x H image is ((W - 1)/2, (H - 1)/2) and the
image covers u in [-0.5, W - 0.5], v in [-0.5, H - 0.5]. A bearing ``b_cam`` projects to
``u = fx b_x / b_z + cx``, ``v = fy b_y / b_z + cy``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from orientrack.errors import OrientrackError

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera without distortion.

    Attributes:
        width, height: image size in pixels.
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in index-centred pixel coordinates (pixel i has its centre at i).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> Array:  # noqa: N802 - the usual name of the intrinsic matrix
        """(3, 3) intrinsic matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def _check_size(width: int, height: int) -> None:
    if int(width) != width or int(height) != height or width < 1 or height < 1:
        raise OrientrackError(
            f"expected a positive integer image size, got width={width!r} height={height!r}"
        )


def camera_from_fov(
    width: int, height: int, fov_x_rad: float = math.radians(60.0), fov_y_rad: float = math.radians(45.0)
) -> Camera:
    """Pinhole camera from its full fields of view: fx = (W/2)/tan(fov_x/2), fy = (H/2)/tan(fov_y/2).

    The principal point is the image centre ((W - 1)/2, (H - 1)/2), so the outer pixel edges (u = -0.5 and
    u = W - 0.5) are exactly fov_x/2 off axis.

    Args:
        width, height: image size in pixels.
        fov_x_rad, fov_y_rad: full horizontal and vertical fields of view in rad, each in (0, π).
    Returns:
        Camera.
    """
    _check_size(width, height)
    for name, fov in (("fov_x_rad", fov_x_rad), ("fov_y_rad", fov_y_rad)):
        if not (0.0 < float(fov) < math.pi):
            raise OrientrackError(f"expected {name} in (0, pi) rad, got {fov!r}")
    fx = (width / 2.0) / math.tan(fov_x_rad / 2.0)
    fy = (height / 2.0) / math.tan(fov_y_rad / 2.0)
    return Camera(int(width), int(height), fx, fy, (width - 1) / 2.0, (height - 1) / 2.0)


def camera_from_focal(width: int, height: int, f_px: float, fy_px: float | None = None) -> Camera:
    """Pinhole camera from a focal length in pixels, principal point at the image centre.

    Args:
        width, height: image size in pixels.
        f_px: focal length fx in pixels (> 0).
        fy_px: optional fy in pixels (default: fx, square pixels).
    Returns:
        Camera.
    """
    _check_size(width, height)
    fy = f_px if fy_px is None else fy_px
    if not (f_px > 0 and fy > 0):
        raise OrientrackError(f"expected positive focal lengths in pixels, got fx={f_px!r} fy={fy!r}")
    return Camera(int(width), int(height), float(f_px), float(fy), (width - 1) / 2.0, (height - 1) / 2.0)


def pixel_bearings(camera: Camera, dtype: type = np.float64) -> NDArray:
    """Unit bearing of every pixel centre in the optical frame (computed once per camera).

    Args:
        camera: the camera.
        dtype: float dtype of the result (float32 for the stitching inner loops).
    Returns:
        (H, W, 3) unit vectors in the optical frame (z forward, x right, y down).
    """
    u = (np.arange(camera.width) - camera.cx) / camera.fx
    v = (np.arange(camera.height) - camera.cy) / camera.fy
    b = np.empty((camera.height, camera.width, 3))
    b[..., 0] = u[None, :]
    b[..., 1] = v[:, None]
    b[..., 2] = 1.0
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    return b.astype(dtype, copy=False)


def border_pixels(camera: Camera, n_per_edge: int = 64) -> Array:
    """Points along the outer edge of the image (u in [-0.5, W-0.5], v in [-0.5, H-0.5]), counter-clockwise.

    Args:
        camera: the camera.
        n_per_edge: points per edge (corners counted once).
    Returns:
        (4 n_per_edge, 2) pixel coordinates (u, v), a closed polygon when read cyclically.
    """
    u0, u1 = -0.5, camera.width - 0.5
    v0, v1 = -0.5, camera.height - 0.5
    s = np.linspace(0.0, 1.0, n_per_edge, endpoint=False)
    top = np.stack([u0 + s * (u1 - u0), np.full_like(s, v0)], -1)
    right = np.stack([np.full_like(s, u1), v0 + s * (v1 - v0)], -1)
    bottom = np.stack([u1 - s * (u1 - u0), np.full_like(s, v1)], -1)
    left = np.stack([np.full_like(s, u0), v1 - s * (v1 - v0)], -1)
    return np.concatenate([top, right, bottom, left])


def bearings_from_pixels(camera: Camera, uv: ArrayLike) -> Array:
    """Unit bearings in the optical frame of pixel coordinates.

    Args:
        camera: the camera.
        uv: (..., 2) index-centred pixel coordinates (u right, v down).
    Returns:
        (..., 3) unit vectors in the optical frame.
    """
    uv = np.asarray(uv, dtype=float)
    b = np.stack(
        [(uv[..., 0] - camera.cx) / camera.fx, (uv[..., 1] - camera.cy) / camera.fy, np.ones(uv.shape[:-1])],
        -1,
    )
    return b / np.linalg.norm(b, axis=-1, keepdims=True)


def project(camera: Camera, d_cam: ArrayLike) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Project optical-frame directions to pixel coordinates.

    Args:
        camera: the camera.
        d_cam: (..., 3) directions in the optical frame (any length).
    Returns:
        u, v: (...,) index-centred pixel coordinates (NaN behind the camera).
        inside: (...,) bool, in front of the camera and within the image (u in [-0.5, W-0.5], v likewise).
    """
    d = np.asarray(d_cam, dtype=float)
    z = d[..., 2]
    front = z > 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(front, camera.fx * d[..., 0] / z + camera.cx, np.nan)
        v = np.where(front, camera.fy * d[..., 1] / z + camera.cy, np.nan)
        inside = front & (u >= -0.5) & (u <= camera.width - 0.5) & (v >= -0.5) & (v <= camera.height - 0.5)
    return u, v, inside


def camera_mount(forward: str, right: str) -> Array:
    """The camera-to-body rotation R_body_cam of a camera whose optical axis points along body axis ``forward`` and
    whose image's right (optical x) along body axis ``right``; its image's down (optical y) is forward × right.

    ``camera_mount("+x", "-y")`` is :data:`orientrack.conventions.R_BODY_CAM` (the ECE276A rig: looking along body
    x, image right toward body -y, down toward body -z).

    Args:
        forward, right: "+x", "-x", "+y", "-y", "+z" or "-z" (a bare axis name means +), perpendicular.
    Returns:
        (3, 3) R_body_cam.
    Raises:
        OrientrackError: an unknown or a parallel pair of axes.
    """

    from orientrack.conventions import SIGNED_AXES

    def axis(name: str) -> Array:
        text = name.strip().lower()
        key = text if text[:1] in "+-" else "+" + text  # a bare axis name means +
        if key not in SIGNED_AXES:
            raise OrientrackError(f"expected a body axis +x, -x, +y, -y, +z or -z, got {name!r}")
        return SIGNED_AXES[key]

    f, r = axis(forward), axis(right)
    if abs(float(f @ r)) > 0.5:
        raise OrientrackError(f"expected perpendicular camera axes, got forward {forward} and right {right}")
    return np.column_stack([r, np.cross(f, r), f])


def cam_rotations(q_world_body: ArrayLike, R_body_cam: ArrayLike | None = None) -> Array:  # noqa: N803
    """Camera orientations R_world_cam = R_world_body @ R_body_cam.

    Args:
        q_world_body: (K, 4) wxyz body orientations.
        R_body_cam: (3, 3) camera-to-body rotation (default :data:`orientrack.conventions.R_BODY_CAM`).
    Returns:
        (K, 3, 3) R_world_cam.
    """
    from orientrack import quat
    from orientrack.conventions import R_BODY_CAM

    q = np.asarray(q_world_body, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4:
        raise OrientrackError(f"expected q_world_body of shape (K, 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise OrientrackError("expected finite q_world_body, got NaN or inf")
    norm = np.linalg.norm(q, axis=1)
    if q.shape[0] and not np.all(norm > 1e-6):
        bad = np.flatnonzero(~(norm > 1e-6))
        raise OrientrackError(
            f"expected (unit) quaternions in q_world_body, got {bad.size} of norm ~0 (rows {bad[:5].tolist()})"
        )
    R_bc = R_BODY_CAM if R_body_cam is None else np.asarray(R_body_cam, dtype=float)
    if R_bc.shape != (3, 3) or not np.allclose(R_bc @ R_bc.T, np.eye(3), atol=1e-6):
        raise OrientrackError(f"expected R_body_cam to be a (3, 3) rotation matrix, got {R_bc!r}")
    return quat.to_matrix(quat.normalize(q)) @ R_bc
