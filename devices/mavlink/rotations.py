"""The autopilots' sensor rotations by enum value, as rotation matrices (v_body = R · v_sensor).

PX4: src/lib/conversion/rotation.h, `enum Rotation` and `rot_lookup` (roll, pitch, yaw in degrees), turned into a
matrix by get_rot_matrix as the matrix library's Dcm of those Euler angles (ZYX: Rz(yaw) · Ry(pitch) · Rx(roll)).
Used for CAL_MAGn_ROT and SENS_BOARD_ROT.

ArduPilot: libraries/AP_Math/rotations.h, `enum Rotation` (COMPASS_ORIENT, AHRS_ORIENTATION), the same sensor-to-
body sense (Vector3::rotate). Its values 0..40 are PX4's (38 is exactly roll 90, pitch 68.8, yaw 293.3 there); from
41 they differ (ArduPilot: PITCH_7, ROLL_45, ROLL_315; PX4: ROLL_270_YAW_180, ...). COMPASS_AUTO_ROT searches up to
ROTATION_ROLL_90_PITCH_315 (40, ROTATION_MAX_AUTO_ROTATION).
"""

from __future__ import annotations

import numpy as np

# value -> (roll, pitch, yaw) degrees, PX4's rot_lookup in enum order (ROTATION_NONE = 0 .. ROLL_270_YAW_315 = 47)
PX4_ROTATIONS: tuple[tuple[int, int, int], ...] = (
    (0, 0, 0), (0, 0, 45), (0, 0, 90), (0, 0, 135), (0, 0, 180), (0, 0, 225), (0, 0, 270), (0, 0, 315),
    (180, 0, 0), (180, 0, 45), (180, 0, 90), (180, 0, 135), (0, 180, 0), (180, 0, 225), (180, 0, 270),
    (180, 0, 315), (90, 0, 0), (90, 0, 45), (90, 0, 90), (90, 0, 135), (270, 0, 0), (270, 0, 45), (270, 0, 90),
    (270, 0, 135), (0, 90, 0), (0, 270, 0), (0, 180, 90), (0, 180, 270), (90, 90, 0), (180, 90, 0), (270, 90, 0),
    (90, 180, 0), (270, 180, 0), (90, 270, 0), (180, 270, 0), (270, 270, 0), (90, 180, 90), (90, 0, 270),
    (90, 68, 293), (0, 315, 0), (90, 315, 0), (270, 0, 180), (270, 0, 270), (0, 90, 180), (0, 9, 180),
    (0, 45, 0), (270, 0, 225), (270, 0, 315),
)


def euler_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """The direction cosine matrix of ZYX Euler angles: Rz(yaw) · Ry(pitch) · Rx(roll)."""
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def px4_rotation(value: int) -> np.ndarray:
    """PX4's rotation matrix for an enum value (CAL_MAGn_ROT, SENS_BOARD_ROT); ValueError when it has none."""
    if not 0 <= int(value) < len(PX4_ROTATIONS):
        raise ValueError(f"PX4 has no rotation {value}")
    return euler_matrix(*PX4_ROTATIONS[int(value)])


ARDUPILOT_ROTATIONS: tuple[tuple[float, float, float], ...] = (
    *PX4_ROTATIONS[:38], (90, 68.8, 293.3), *PX4_ROTATIONS[39:41], (0, 7, 0), (45, 0, 0), (315, 0, 0),
)


def ardupilot_rotation(value: int) -> np.ndarray:
    """ArduPilot's rotation matrix for an enum value (COMPASS_ORIENT); ValueError when it has none."""
    if not 0 <= int(value) < len(ARDUPILOT_ROTATIONS):
        raise ValueError(f"ArduPilot has no rotation {value}")
    return euler_matrix(*ARDUPILOT_ROTATIONS[int(value)])
