"""How the board lies, from gravity at the first still: the quarter-turn rotation that makes it level.

A board on a table can lie face up, face down or on any of its four edges; a chip can be soldered upside down. In
each case gravity at rest points along one of the board's axes, and a signed permutation (a rotation by quarter
turns) takes that axis to body z (down, FRD). That is the part of ArduPilot's COMPASS_AUTO_ROT idea (try the
standard rotations, keep the one the data agree with) that one still and one level turn can decide; which way is
"forward" on an edge-down board is a convention (below), and a magnetometer whose own axes are mirrored against the
IMU's shows as a field that turns the same way as the gyro (`mag_turns_with_gyro`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MAX_OFF_AXIS_DEG = 25.0   # farther than this from every axis, the board is not lying on a face or an edge

# The board's down axis -> (R with level = R @ board, how it lies). Face down keeps x forward (a turn about x);
# on an edge, x stays forward too; standing on its nose or tail, the face's normal becomes forward.
_MOUNTS = {
    (2, +1): (np.eye(3), "lies face up"),
    (2, -1): (np.diag([1.0, -1.0, -1.0]), "lies face down"),
    (1, +1): (np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), "lies on its right edge"),
    (1, -1): (np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]), "lies on its left edge"),
    (0, +1): (np.array([[0, 0, -1.0], [0, 1, 0], [1, 0, 0]]), "stands on its front edge"),
    (0, -1): (np.array([[0, 0, 1.0], [0, 1, 0], [-1, 0, 0]]), "stands on its back edge"),
}


@dataclass(frozen=True)
class Mount:
    matrix: np.ndarray      # level body = matrix @ the board's body frame
    description: str        # "lies face down"
    off_axis_deg: float     # how far gravity is from the chosen axis

    @property
    def identity(self) -> bool:
        return bool(np.array_equal(self.matrix, np.eye(3)))


def mount_from_gravity(accel_mean) -> Mount | None:
    """The mount that makes gravity point along body z, or None when gravity lies between the axes."""
    a = np.asarray(accel_mean, dtype=float)
    norm = float(np.linalg.norm(a))
    if not norm > 0:
        return None
    down = -a / norm  # at rest the accelerometer reads -g along down (specific force)
    axis = int(np.argmax(np.abs(down)))
    off = math.degrees(math.acos(min(1.0, abs(float(down[axis])))))
    if off > MAX_OFF_AXIS_DEG:
        return None
    matrix, text = _MOUNTS[(axis, 1 if down[axis] > 0 else -1)]
    return Mount(matrix.copy(), text, off)


def mag_turns_with_gyro(yaw_deg, mx, my) -> bool | None:
    """True when the horizontal field turns the same way as the gyro's yaw (a mirrored magnetometer frame).

    Turning the board clockwise turns the field it sees anticlockwise. The field's azimuth is taken around the
    middle of the readings (a full turn's circle), so a hard iron larger than the horizontal field does not hide
    its turning. None when the turn is too short to tell.
    """
    yaw = np.asarray(yaw_deg, dtype=float)
    x, y = np.asarray(mx, dtype=float), np.asarray(my, dtype=float)
    if yaw.size < 20 or np.ptp(yaw) < 180.0:
        return None
    x0, y0 = 0.5 * (x.max() + x.min()), 0.5 * (y.max() + y.min())
    azimuth = np.degrees(np.unwrap(np.arctan2(y - y0, x - x0)))
    slope = np.polyfit(yaw, azimuth, 1)[0]
    return bool(slope > 0.5) if abs(slope) > 0.5 else None
