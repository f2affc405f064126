"""Rotations the filter needs: the gyro integrated into quaternions, rotation matrices, vectors turned about
axes, and the level frame of a body given its down direction."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def integrate_gyro(w: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4) [w, x, y, z] of body -> start frame, integrating the mean rate over each step exactly."""
    mid = 0.5 * (w[1:] + w[:-1])
    angle = np.linalg.norm(mid, axis=1) * dt
    half = 0.5 * angle
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 0, angle, 1.0) * dt, 0.5 * dt)
    steps = np.column_stack([np.cos(half), mid * k[:, None]])  # increment quaternions, body frame
    q = np.concatenate([[[1.0, 0.0, 0.0, 0.0]], _prefix_products(steps)])
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _prefix_products(dq: np.ndarray) -> np.ndarray:
    """dq_0 * dq_1 * ... * dq_k (Hamilton products) for every k: quaternion products are associative, so
    log2(N) doubling steps in numpy (Hillis-Steele) replace the sequential loop."""
    out = dq.copy()
    shift = 1
    while shift < len(out):
        out[shift:] = hamilton(out[:-shift], out[shift:])
        shift *= 2
    return out


def hamilton(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamilton products a * b of quaternions (N, 4) [w, x, y, z]."""
    a0, a1, a2, a3 = a.T
    b0, b1, b2, b3 = b.T
    return np.column_stack([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
                            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
                            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0])


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of unit quaternions (N, 4) [w, x, y, z]."""
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


def quaternions_from_matrices(R: np.ndarray) -> np.ndarray:
    """Unit quaternions [w, x, y, z] (w >= 0) of rotation matrices (N, 3, 3)."""
    xyzw = Rotation.from_matrix(R).as_quat()
    q = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def unit(v: np.ndarray) -> np.ndarray:
    """Each row scaled to length one."""
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def rotate_about(v: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: rotate each row of v about the unit axis row by angle (rad), right-handed."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * s + axis * np.einsum("ni,ni->n", axis, v)[:, None] * (1 - c)


def level_heading(m_b: np.ndarray, down_b: np.ndarray) -> np.ndarray:
    """Tilt-compensated heading (deg) of body-frame field vectors, given the down direction in the body frame."""
    east = np.cross(down_b, m_b)  # horizontal, east of the field's north
    north = np.cross(east, down_b)
    x_b = np.array([1.0, 0.0, 0.0])
    # heading of the body x axis: its components along north and east
    return np.degrees(np.arctan2(np.einsum("ni,i->n", east, x_b) / np.linalg.norm(east, axis=1),
                                 np.einsum("ni,i->n", north, x_b) / np.linalg.norm(north, axis=1)))


def level_to_body(level: np.ndarray, down_b: np.ndarray) -> np.ndarray:
    """Vectors given in the body's level frame (heading-aligned, horizontal) expressed in the body frame."""
    x_b = np.array([1.0, 0.0, 0.0])
    fwd = x_b - down_b * down_b[:, :1]  # body x projected on the horizontal plane
    fwd = unit(fwd)
    right = np.cross(down_b, fwd)
    return level[:, :1] * fwd + level[:, 1:2] * right + level[:, 2:3] * down_b
