"""good / acceptable / poor for a calibration, from its estimated heading error and its fit residual.

The thresholds are stated with the verdict, so the user sees what it rests on:
- the estimated heading error (RMS over the turn, degrees): good up to GOOD_DEG, acceptable up to ACCEPTABLE_DEG;
  a hand-held compass reads to about a degree or two, and beyond five degrees a heading is a rough direction;
- the fit residual (RMS, µT), where the method has one in µT: above ArduPilot's default compass-calibration fitness
  (AP_COMPASS_CALIBRATION_FITNESS_DEFAULT, 16 mGauss = 1.6 µT, libraries/AP_Compass/AP_Compass.h) the field did not
  fit one ellipsoid, so the verdict is at most acceptable.
How well the estimate tracks the true error is measured elsewhere (the README); this module only applies the limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

GOOD_DEG = 2.0
ACCEPTABLE_DEG = 5.0
FIT_RESIDUAL_LIMIT_UT = 1.6


@dataclass(frozen=True)
class Verdict:
    label: str          # "good", "acceptable", "poor" or "unknown"
    reason: str         # why, with the thresholds

    def to_dict(self) -> dict:
        return {"label": self.label, "reason": self.reason, "good_deg": GOOD_DEG, "acceptable_deg": ACCEPTABLE_DEG,
                "fit_residual_limit_uT": FIT_RESIDUAL_LIMIT_UT}


def verdict(est_heading_deg, fit_residual_uT=None) -> Verdict:
    est = _number(est_heading_deg)
    residual = _number(fit_residual_uT)
    limits = f"good ≤ {GOOD_DEG:g}°, acceptable ≤ {ACCEPTABLE_DEG:g}°, else poor"
    if est is None:
        return Verdict("unknown", f"no estimated heading error ({limits})")
    label = "good" if est <= GOOD_DEG else "acceptable" if est <= ACCEPTABLE_DEG else "poor"
    reason = f"estimated heading error {_beside_limits(est)}° RMS ({limits})"
    if residual is not None and residual > FIT_RESIDUAL_LIMIT_UT and label == "good":
        label = "acceptable"
        reason += (f"; fit residual {residual:.2f} µT is above {FIT_RESIDUAL_LIMIT_UT:g} µT (ArduPilot's default "
                   "fitness), so the field is not one clean ellipsoid")
    return Verdict(label, reason)


def _beside_limits(value: float) -> str:
    """`value` with one decimal, or more where one would round it onto a limit it is beside (2.04 is not "2.0",
    which reads as within "good ≤ 2°")."""
    for digits in range(1, 5):
        text = f"{value:.{digits}f}"
        shown = float(text)
        if all((shown <= limit) == (value <= limit) and (shown != limit or value == limit)
               for limit in (GOOD_DEG, ACCEPTABLE_DEG)):
            return text
    return f"{value:.6g}"


def refuse_poor(quality: dict, *, force: bool, source: str = "The calibration") -> tuple[Verdict, list[str]]:
    """The verdict of a fit's quality figures; a "poor" one is refused (CalibrationRefused, exit 1) as `calibrate`
    refuses it, unless `force`, which returns it with a warning.

    A poor estimate is not refused when the calibration itself is sound in field units: its readings fit one
    ellipsoid within ArduPilot's fitness (FIT_RESIDUAL_LIMIT_UT), and it is clearly better than the calibration it
    replaces on the recording's own held-out evidence (improvement_z beyond the judge's significance). The
    estimate is heading against the gyro track, so it also holds what no calibration removes (a room whose field
    varies, a gyro that drifts); shipping the clearly better calibration is then right, with a warning saying so."""
    from magcal.errors import CalibrationRefused
    from magcal.fit.evidence import SIGNIFICANCE

    result = verdict(quality.get("est_heading_rms_deg"), quality.get("fit_rms_uT"))
    if result.label != "poor":
        return result, []
    residual, z = _number(quality.get("fit_rms_uT")), _number(quality.get("improvement_z"))
    if residual is not None and residual <= FIT_RESIDUAL_LIMIT_UT and z is not None and z > SIGNIFICANCE:
        return result, [f"{source} has a poor estimate ({result.reason}), but it fits the field to {residual:.2f} µT "
                        f"(≤ {FIT_RESIDUAL_LIMIT_UT:g} µT) and is clearly better than the calibration it replaces "
                        f"({z:.1f} standard errors): what disagrees is the heading reference (a disturbed room or a "
                        "drifting gyro); it was kept, so check the heading away from steel and magnets."]
    if not force:
        raise CalibrationRefused(f"{source} is poor: {result.reason}; nothing was saved (turn again away from steel "
                                 "and magnets, or pass --force to use it anyway).")
    return result, [f"{source} is poor ({result.reason}); used anyway because of --force."]


def _number(value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None
