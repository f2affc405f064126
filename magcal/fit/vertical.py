"""The vertical of a level turn's calibration: what the turn alone cannot see, from the Earth's dip or a second,
tilted circle.

On a level turn the vertical hard iron h_z and the vertical field V are both constant in the board's z axis, so
the turn determines only their combination. Two things settle them:

- the Earth's dip, when the user gives the field or a location (`vertical_from_dip`): V must be H tan(dip);
- a second circle with the board tipped up on an edge (`vertical_from_tilted_circle`): the vertical axis now
  sees part of the horizontal field too, and the field's strength must be the same on both circles.
"""

from __future__ import annotations

import math

import numpy as np

from magcal.calibration import Calibration
from magcal.fit.common import attitude_matrices
from magcal.threads import single_threaded_blas


def vertical_from_dip(cal, data, field):
    """A copy of `cal` whose vertical hard iron makes the corrected field's dip equal the Earth's (`field`, a
    magcal.earth_field.EarthField) on these (level) readings, with the field strength and dip it then has.

    On level readings the corrected vertical is s_zz (m_z - h_z) and the horizontal part H is what the turn
    measured, so the vertical must be H tan(dip): h_z moves by (V_now - H tan(dip)) / s_zz. The readings' small
    tilts are undone with the attitude filter's roll and pitch before measuring V and H.
    """
    out = Calibration.from_dict(cal.to_dict())
    nav = np.einsum("kij,kj->ki", attitude_matrices(np.zeros(len(data)), data.pitch, data.roll), cal.correct(data.mag))
    horizontal = float(np.median(np.hypot(nav[:, 0], nav[:, 1])))
    vertical_now = float(np.median(nav[:, 2]))
    vertical = horizontal * math.tan(math.radians(field.dip_deg))
    out.hard_iron = out.hard_iron + np.array([0.0, 0.0, (vertical_now - vertical) / cal.soft_iron[2, 2]])
    out.field_uT = math.hypot(horizontal, vertical)
    out.dip_deg = field.dip_deg
    return out


@single_threaded_blas()
def vertical_from_tilted_circle(cal, level_mag: np.ndarray, tilted_mag: np.ndarray):
    """A copy of `cal` (from the level turn) whose vertical hard iron h_z makes the corrected field's strength the
    same on the level and the tilted readings; None when the tilted circle shows too little of the vertical.

    The vertical gain s_zz is kept as the level fit set it (the mean of the horizontal gains: two circles leave
    the gain and the offset of one axis poorly separated, and a chip's axes differ in gain by a few per cent).
    With the level turn's horizontal calibration, each reading's corrected horizontal part u = b_x^2 + b_y^2 is
    known, and |b|^2 = u + s^2 (m_z - h_z)^2 = F^2 is the same for all, so u + s^2 m_z^2 = A + B m_z with
    B = 2 s^2 h_z and A = F^2 - s^2 h_z^2: one straight-line least-squares fit, robust (Cauchy weights) to a
    stretch of the circles passing iron.
    """
    mag = np.vstack([level_mag, tilted_mag])
    soft = np.asarray(cal.soft_iron, dtype=float)
    horizontal = (mag[:, :2] - cal.hard_iron[:2]) @ soft[:2, :2].T
    s_zz = float(soft[2, 2])
    z = mag[:, 2]
    if np.std(tilted_mag[:, 2]) < 2.0 * max(np.std(level_mag[:, 2]), 0.1):
        return None  # the tilted circle shows no more of the vertical than the level one
    y = np.sum(horizontal**2, axis=1) + s_zz**2 * z * z
    design = np.column_stack([np.ones_like(z), z])
    weight = np.ones(len(z))
    for _ in range(5):
        sw = np.sqrt(weight)
        coef = np.linalg.lstsq(design * sw[:, None], y * sw, rcond=None)[0]
        resid = y - design @ coef
        scale = max(1.4826 * float(np.median(np.abs(resid))), 1e-9)
        weight = 1.0 / (1.0 + (resid / (2.5 * scale)) ** 2)
    big_a, big_b = coef
    h_z = big_b / (2.0 * s_zz**2)
    field_sq = big_a + s_zz**2 * h_z**2
    if not field_sq > 0:
        return None
    out = Calibration.from_dict(cal.to_dict())
    out.hard_iron = np.array([cal.hard_iron[0], cal.hard_iron[1], h_z])
    out.field_uT = math.sqrt(field_sq)
    level_corrected = out.correct(level_mag)
    out.dip_deg = math.degrees(math.atan2(float(np.median(level_corrected[:, 2])),
                                          float(np.median(np.hypot(level_corrected[:, 0], level_corrected[:, 1])))))
    return out
