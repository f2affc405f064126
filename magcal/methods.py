"""The calibration methods by name: the one list that the CLI's choices, `auto`, `evaluate`, the plots and the
help read, with what each method models, assumes and needs. Only facts, no maths, so that a command's options can
be built without importing the fits (and scipy); `magcal.fit.registry` gives each name its fit function.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Method:
    name: str
    summary: str        # one line, for help texts
    model: str
    assumes: str
    needs: str
    planar: bool        # its heading is 2-D, atan2(-my', mx'): the board must stay level
    plain_iron: bool    # hard and symmetric soft iron only (once a deviation curve is dropped): what a board that
    #                     stores no deviation terms (a MotionCal sketch, an ArduPilot vehicle) can hold


# Most general first: auto tries them in this order and, forced with everything refused, uses the first.
FITTED = (
    Method("joint", "hard and soft iron, start heading and Earth field fitted against the gyro track",
           "m = M R(attitude)ᵀ B + h, attitude from the EKF",
           "the gyro's attitude is right over the recording; room iron is local (consensus)",
           "a level full turn, or 3-D motion", planar=False, plain_iron=True),
    Method("ellipsoid", "3-D hard iron and symmetric soft iron, tilt-compensated",
           "m = S⁻¹ b + h with |b| constant", "the field's strength is the same everywhere the board went",
           "readings spread over the sphere", planar=False, plain_iron=True),
    Method("sinusoidal", "the paper's eq. 7: azimuth error as a sinusoid of the azimuth",
           "azimuth against the gyro's rotation angle (paper eq. 7)",
           "board level, the gyro's yaw right over the turn", "a level full turn", planar=True, plain_iron=False),
    Method("linear", "the paper's eq. 5-6: azimuth against the EKF rotation angle",
           "azimuth against the gyro's rotation angle (paper eq. 5-6)",
           "board level, the gyro's yaw right over the turn", "a level full turn", planar=True, plain_iron=False),
    Method("conventional", "ellipse to circle (the paper's reference [7])", "readings lie on an ellipse in x, y",
           "board level (2-D), steady field", "a level full turn", planar=True, plain_iron=True),
)
AUTO = Method("auto", "picks one by cross-validation against the gyro track", "the above, scored against the gyro",
              "gyro and magnetometer share one clock; the gyro's scale is right over a few seconds",
              "turns of 30° or more within 3 s (3-D)", planar=False, plain_iron=False)

BY_NAME = {method.name: method for method in (AUTO, *FITTED)}
FITTED_NAMES = tuple(method.name for method in FITTED)
PAPER_ORDER = tuple(reversed(FITTED_NAMES))  # the paper's methods first, then the two beyond it: for tables
METHOD_NAMES = (AUTO.name, *PAPER_ORDER)     # what --method takes
PLANAR_NAMES = tuple(method.name for method in FITTED if method.planar)
PLAIN_IRON_NAMES = tuple(method.name for method in FITTED if method.plain_iron)


def assumptions_table() -> str:
    """The README's table of what each method assumes (Markdown)."""
    lines = ["| method | model | assumes | needs |", "| --- | --- | --- | --- |"]
    lines += [f"| {m.name} | {m.model} | {m.assumes} | {m.needs} |" for m in (*reversed(FITTED), AUTO)]
    return "\n".join(lines)
