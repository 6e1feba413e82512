"""Vectorized unit-quaternion arithmetic (scalar-last ``(x, y, z, w)``, as scipy's ``Rotation.as_quat``).

The walker composes thousands of rotations per stride; scipy's ``Rotation`` composition and Euler
construction carry a per-call overhead that dominated the simulator's cost, so the hot paths use
these plain numpy forms and hand :class:`scipy.spatial.transform.Rotation` the result.
"""

from __future__ import annotations

import numpy as np


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b``, the rotation ``R_a · R_b``, broadcasting over leading axes."""
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def conjugate(q: np.ndarray) -> np.ndarray:
    """The inverse rotation of unit quaternions."""
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def about_axis(axis: int, angle_rad: np.ndarray) -> np.ndarray:
    """(n, 4) rotations by ``angle_rad`` about the coordinate axis 0 (x), 1 (y) or 2 (z)."""
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)
    q = np.zeros(half.shape + (4,))
    q[..., axis] = np.sin(half)
    q[..., 3] = np.cos(half)
    return q


def from_euler_xyz_deg(euler_deg: np.ndarray) -> np.ndarray:
    """Extrinsic x-y-z Euler angles (deg), ``R = Rz·Ry·Rx``: scipy's ``from_euler("xyz", ..., degrees=True)``."""
    half = 0.5 * np.radians(np.asarray(euler_deg, dtype=np.float64))
    cx, cy, cz = np.cos(half[..., 0]), np.cos(half[..., 1]), np.cos(half[..., 2])
    sx, sy, sz = np.sin(half[..., 0]), np.sin(half[..., 1]), np.sin(half[..., 2])
    return np.stack(
        [
            sx * cy * cz - cx * sy * sz,
            cx * sy * cz + sx * cy * sz,
            cx * cy * sz - sx * sy * cz,
            cx * cy * cz + sx * sy * sz,
        ],
        axis=-1,
    )


def from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors (rad) to unit quaternions."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    # sin(θ/2)/θ, with its series near 0.
    scale = np.where(angle > 1e-8, np.sin(0.5 * angle) / np.maximum(angle, 1e-300), 0.5 - angle**2 / 48.0)
    return np.concatenate([rotvec * scale, np.cos(0.5 * angle)], axis=-1)


def to_rotvec(q: np.ndarray) -> np.ndarray:
    """Unit quaternions to rotation vectors (rad), the shorter way round."""
    q = np.where(q[..., 3:] < 0.0, -q, q)
    vector = q[..., :3]
    sine = np.linalg.norm(vector, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sine, q[..., 3:])
    scale = np.where(sine > 1e-12, angle / np.maximum(sine, 1e-300), 2.0)
    return vector * scale
