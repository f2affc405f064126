"""Axis maps: how a chip's x, y, z become the body frame (FRD: x forward, y right, z down).

A map is written "x=-y,y=x,z=z": body x = -chip y, body y = chip x, body z = chip z. It may also be
given as a 3x3 matrix M (nested sequences) with body = M @ chip. An accelerometer and gyroscope map must be a
proper rotation (the gyro's right-hand rule needs a right-handed chip frame), so a mirrored IMU map is refused:
it means one axis sign is wrong. A magnetometer map may mirror: some chips' documented axes form a left-handed
frame (the LIS2MDL against an LSM6DS: ST st-mems-ispu sensor_fusion_9x mounts accel/gyro "ENU", the mag "ESU";
the LSM9DS1's magnetometer x is reversed, PX4 DriverFramework's LSM9DS1 driver).
"""

from __future__ import annotations

import math

from devices.errors import DeviceError

IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
# A chip lying component side up with its x axis forward has z up; FRD wants z down: turn 180° about x.
CHIP_FACE_UP = "x=x,y=-y,z=-z"


class AxisMapError(DeviceError):
    """An axis map string or matrix that does not describe a rotation."""


def parse_axis_map(spec, proper=True):
    """A 3x3 tuple matrix from an "x=..,y=..,z=.." string or a 3x3 matrix; raises AxisMapError.

    proper=False accepts a mirrored signed permutation (a magnetometer map)."""
    if isinstance(spec, str):
        return _parse_string(spec, proper)
    try:
        rows = tuple(tuple(float(v) for v in row) for row in spec)
    except (TypeError, ValueError):
        raise AxisMapError(f"Axis map {spec!r} is neither a string like 'x=-y,y=x,z=z' nor a 3x3 matrix.") from None
    if len(rows) != 3 or any(len(row) != 3 for row in rows):
        raise AxisMapError(f"Axis map matrix must be 3x3, got {len(rows)} rows of lengths {[len(r) for r in rows]}.")
    _check_rotation(rows, str(spec), proper)
    return rows


def _parse_string(spec, proper=True):
    rows = {}
    for part in spec.replace(" ", "").lower().split(","):
        body, sep, chip = part.partition("=")
        sign = -1.0 if chip.startswith("-") else 1.0
        chip = chip.lstrip("+-")
        if not sep or body not in "xyz" or len(body) != 1 or chip not in ("x", "y", "z") or body in rows:
            raise AxisMapError(
                f"Axis map {spec!r} is not of the form 'x=-y,y=x,z=z' (each body axis once, each "
                f"equal to a signed chip axis)."
            )
        row = [0.0, 0.0, 0.0]
        row["xyz".index(chip)] = sign
        rows[body] = tuple(row)
    if set(rows) != {"x", "y", "z"}:
        raise AxisMapError(f"Axis map {spec!r} must give all three body axes x, y and z.")
    matrix = (rows["x"], rows["y"], rows["z"])
    _check_rotation(matrix, spec, proper)
    return matrix


def _check_rotation(m, spec, proper=True):
    for i in range(3):
        for j in range(3):
            dot = sum(m[i][k] * m[j][k] for k in range(3))
            if not math.isfinite(dot) or abs(dot - (1.0 if i == j else 0.0)) > 1e-3:
                raise AxisMapError(f"Axis map {spec} is not a rotation: its rows must be orthonormal.")
    if proper and determinant(m) < 0:
        raise AxisMapError(
            f"Axis map {spec} mirrors the frame (determinant -1); an accelerometer/gyroscope frame is "
            f"right-handed, so one axis sign is wrong."
        )


def determinant(m):
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))  # fmt: skip


def matmul(a, b):
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3))


def transpose(m):
    return tuple(tuple(m[j][i] for j in range(3)) for i in range(3))


def apply(m, v):
    """m @ v for a 3-vector v."""
    return tuple(m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] for i in range(3))


def format_axis_map(m):
    """The "x=..,y=..,z=.." string of a signed-permutation matrix (a general rotation prints as a matrix)."""
    parts = []
    for body, row in zip("xyz", m):
        nonzero = [(i, v) for i, v in enumerate(row) if abs(v) > 1e-9]
        if len(nonzero) != 1 or abs(abs(nonzero[0][1]) - 1.0) > 1e-9:
            return repr(m)
        i, v = nonzero[0]
        parts.append(f"{body}={'-' if v < 0 else ''}{'xyz'[i]}")
    return ",".join(parts)
