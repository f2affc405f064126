"""The `axes=` option's one syntax, for every address scheme: how a board's chip axes become the body frame (FRD).

    axes=x,-y,-z        body x = chip x, body y = -chip y, body z = -chip z (a chip lying face up, x forward)

Each body axis, in the order x, y, z, names the signed chip axis it is. The older i2c:// form "x=x,y=-y,z=-z" says
the same and is still read. Whether a map may mirror the frame is for the sensor it is applied to (an IMU's must be
a rotation); this module only reads and writes the text.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from devices.errors import AddressError

FORM = "x,-y,-z (body x, y, z as signed chip axes)"


def parse_axes(spec: object) -> np.ndarray:
    """'x,-y,-z' (or 'x=x,y=-y,z=-z') -> the 3x3 signed permutation P with body = P @ chip; AddressError if not."""
    text = str(spec).replace(" ", "").lower()
    parts = text.split(",")
    if all("=" in p for p in parts) and len(parts) == 3:
        named = dict(p.partition("=")[::2] for p in parts)
        parts = [named.get(axis, "?") for axis in "xyz"] if set(named) == {"x", "y", "z"} else ["?"]
    rows: list[np.ndarray] = []
    for part in parts:
        axis = part.lstrip("+-")
        if axis not in ("x", "y", "z") or len(part) - len(axis) > 1:
            rows = []
            break
        row = np.zeros(3)
        row["xyz".index(axis)] = -1.0 if part.startswith("-") else 1.0
        rows.append(row)
    if len(rows) != 3 or sorted(np.abs(np.array(rows)).argmax(axis=1)) != [0, 1, 2]:
        raise AddressError(f"An axis map names each chip axis once with an optional sign, like {FORM}; "
                           f"{spec!r} is not one.")
    return np.array(rows)


def format_axes(matrix: Any) -> str:
    """The `axes=` text of a signed permutation (inverse of parse_axes)."""
    m = np.asarray(matrix, dtype=float)
    out = []
    for row in m:
        i = int(np.argmax(np.abs(row)))
        out.append(("-" if row[i] < 0 else "") + "xyz"[i])
    return ",".join(out)
