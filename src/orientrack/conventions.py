"""THE one place that states orientrack's conventions. Every other module follows these.

Quaternions
    ``(w, x, y, z)`` order, Hamilton product, unit norm. ``q`` and ``-q`` are the same rotation.
    ``q_a_b`` rotates coordinates in frame ``b`` into frame ``a``: ``v_a = q_a_b ⊗ [0, v_b] ⊗ q_a_b*``.
    Composition reads as a chain whose inner frames cancel: ``q_a_c = q_a_b ⊗ q_b_c``.
    SciPy's (x, y, z, w) order appears only in :func:`orientrack.quat.from_xyzw` / ``to_xyzw``.

Rotation matrices
    ``R_a_b`` maps coordinates in frame ``b`` to frame ``a``: ``v_a = R_a_b @ v_b``.

Frames
    world: z up (gravity points along world -z, so a static accelerometer reads +1 g along body z when level).
    body / imu: x forward, y left, z up (the ECE276A rig). The estimated trajectory is ``q_world_body``.
    camera (optical): z forward along the optical axis, x right, y down. The default mounting is
    optical z = body x, optical x = body -y, optical y = body -z (:data:`R_BODY_CAM`).

Perturbations
    Tangent-space increments are right perturbations: ``q ⊕ δ = q ⊗ exp(δ)`` with ``δ`` a rotation
    vector in the body frame (``R exp(δ^)``); every Jacobian in the package is with respect to these.

Units
    SI inside: rad, rad/s, s; accelerations in g (standard gravity :data:`G_M_S2`). Degrees exist only at
    the edges (CLI flags, printed tables, plot axes).

Euler angles (plots and tables only)
    roll, pitch, yaw = intrinsic z-y'-x'' (aerospace): ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
"""

import numpy as np

G_M_S2 = 9.80665
"""Standard gravity in m/s^2, to convert m/s^2 readings (BROAD) into g."""

GRAVITY_UP_WORLD = np.array([0.0, 0.0, 1.0])
"""What a static, level accelerometer measures in world coordinates: the specific force, +1 g along world z."""

R_BODY_CAM = np.array(
    [
        [0.0, 0.0, 1.0],
        [-1.0, 0.0, 0.0],
        [0.0, -1.0, 0.0],
    ]
)
"""Default camera-to-body rotation: optical z -> body x, optical x -> body -y, optical y -> body -z."""

SIGNED_AXES = {
    "+x": np.array([1.0, 0.0, 0.0]),
    "-x": np.array([-1.0, 0.0, 0.0]),
    "+y": np.array([0.0, 1.0, 0.0]),
    "-y": np.array([0.0, -1.0, 0.0]),
    "+z": np.array([0.0, 0.0, 1.0]),
    "-z": np.array([0.0, 0.0, -1.0]),
}
"""The six signed axes by name, as the command line and the reports spell them ("+x", "-y", ...); read-only."""
for _axis in SIGNED_AXES.values():
    _axis.setflags(write=False)
