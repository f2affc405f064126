"""Quality gates: refuse a calibration the data cannot support, with one sentence saying why and what to do.

Each gate measures one figure, returns it (it goes into the result's quality dict) and, when the figure is out of
bounds, raises CalibrationRefused; with force=True the refusal becomes a warning on the result instead.
"""

from __future__ import annotations

import numpy as np

from magcal.angles import wrap_360
from magcal.errors import CalibrationRefused
from magcal.fit.common import DIRECTION_CELLS, MIN_SPREAD_RATIO, direction_cell, spread_ratio
from magcal.fit.coverage import field_directions, gaps

MIN_READINGS = 100  # the paper samples the turn every degree (360 readings); 100 still gives a reading per 4°
MIN_COVERAGE_DEG = 330.0
MAX_GAP_DEG = 30.0
PARTIAL_TURN_MIN_DEG = 270.0  # three quarters of a turn pass at least three of the four headings where a body
#   axis lines up with the field, so every axis's offset is seen at one extreme at least and one axis's at both;
#   a shorter arc leaves an axis's offset and gain to extrapolation (on the synthetic turns of the tests: 5° of
#   heading error after 216°, 13° after 144°, under 1° after 314°), so it is refused
MAX_TILT_2D_DEG = 10.0  # 95th percentile; at a dip of 60-70° an uncompensated 10° tilt moves the heading ~20°
MAX_FIELD_SPREAD = 0.35  # std/mean of the corrected field magnitude; the simulator's place C (the paper's worst
#   place, which its methods still calibrate) reaches 0.28; a magnet swept past the board goes far beyond
# The limits of a magnetometer-only 3-D fit, whose residual is all the evidence it has (the gyro-aided fits are
# judged by the gyro, magcal.fit.judge): the field's best tools refuse above these.
MAX_FIT_RMS_UT = 1.6  # ArduPilot CompassCalibrator: fitness (mean squared residual) at most COMPASS_CAL_FIT^2,
#   default 16 mGauss = 1.6 µT
MAX_MAGNITUDE_VARIANCE = 0.045  # MotionCal: Send Cal while the magnitude variance (std / mean of |corrected|) < 4.5 %


FORCED_PREFIX = "forced past a quality gate: "


class NoCalibration(CalibrationRefused):
    """A fit that cannot give any calibration, even forced. `unforced_reason` is the refusal the same fit gives
    unforced (an earlier gate's, when one failed first), so a caller that fits once, forced, can still say it."""

    def __init__(self, message: str, unforced_reason: str):
        super().__init__(message)
        self.unforced_reason = unforced_reason


class Gates:
    """Runs the gates for one fit; collects warnings when forced."""

    def __init__(self, method: str, force: bool = False):
        self.method = method
        self.force = force
        self.warnings: list[str] = []

    def refuse_if(self, bad: bool, message: str) -> None:
        if not bad:
            return
        if self.force:
            self.warnings.append(f"{FORCED_PREFIX}{message}")
            return
        raise CalibrationRefused(message)

    def impossible(self, message: str) -> None:
        """A fit that cannot give any calibration at all: refused even when forced."""
        message = f"the {self.method} fit cannot give a calibration: {message}."
        raise NoCalibration(message, unforced_reason(self.warnings) or message)

    def readings(self, n: int, minimum: int = MIN_READINGS) -> float:
        self.refuse_if(
            n < minimum,
            f"only {n} magnetometer readings ({minimum} needed for {self.method}); turn more slowly or record longer.",
        )
        return float(n)

    def coverage(self, yaw_rad: np.ndarray) -> tuple[float, float]:
        """(degrees swept by the turn, largest direction gap in degrees), from the gyro's rotation angle."""
        coverage, gap = turn_coverage(yaw_rad)
        self.refuse_if(
            coverage < MIN_COVERAGE_DEG,
            f"the turn covers only {coverage:.0f}° ({MIN_COVERAGE_DEG:.0f}° needed); turn a full circle slowly.",
        )
        self.refuse_if(
            gap > MAX_GAP_DEG,
            f"the readings leave a {gap:.0f}° gap in direction (at most {MAX_GAP_DEG:.0f}° allowed); turn more "
            "slowly and evenly so the magnetometer sees every direction.",
        )
        return coverage, gap

    def motion(self, data, partial_turns: bool = False) -> dict:
        """Judge the information the motion holds, not a script: readings spread in 3-D (a board tumbled in the
        hand) need no full yaw turn; readings in one plane (a level turn) are judged by the turn's coverage.
        partial_turns: a fit that can take a partial level turn (PARTIAL_TURN_MIN_DEG or more, no gap over
        MAX_GAP_DEG inside the arc) for what it determines; figures["partial_turn"] is then 1."""
        figures = {"spread_ratio": spread_ratio(data.mag), "sphere_coverage": sphere_coverage(data.mag)}
        if figures["spread_ratio"] >= MIN_SPREAD_RATIO:
            return figures
        swept, gap = turn_coverage(data.yaw)
        inner = inner_gap_deg(data.yaw)
        if partial_turns and PARTIAL_TURN_MIN_DEG <= swept < MIN_COVERAGE_DEG and inner <= MAX_GAP_DEG:
            figures.update(coverage_deg=swept, max_gap_deg=inner, partial_turn=1.0)
            return figures
        self.refuse_if(
            partial_turns and swept < PARTIAL_TURN_MIN_DEG,
            f"the turn covers only {swept:.0f}° (a full circle, {MIN_COVERAGE_DEG:.0f}°, calibrates fully, and at "
            f"least {PARTIAL_TURN_MIN_DEG:.0f}° the hard iron and gains alone); turn a full circle slowly.",
        )
        figures["coverage_deg"], figures["max_gap_deg"] = self.coverage(data.yaw)
        return figures

    def directions(self, data, corrected: np.ndarray, level_turn: bool = False) -> dict:
        """A 3-D fit needs the field seen from most directions (`magcal.fit.coverage`: MotionCal's 100 regions,
        at most 15 % empty). `level_turn`: the readings are also a level turn (mostly level), which determines
        the level-turn calibration; it then passes on the turn's coverage instead."""
        found = gaps(field_directions(data, corrected))
        figures = {"direction_regions_empty": found.empty_share, "direction_gap_error": found.gap_error}
        if found.passes:
            return figures
        if level_turn:
            figures["coverage_deg"], figures["max_gap_deg"] = self.coverage(data.yaw)
            return figures
        self.refuse_if(True, f"the motion showed the field from too few directions for a 3-D calibration: "
                             f"{found.describe()}; tip the board nose up and down and roll it onto each side "
                             "(or turn it one full level circle for a level-turn calibration).")
        return figures

    def residual(self, fit_rms_uT: float, spread: float, field_uT: float) -> dict:
        """A magnetometer-only fit's residual, in µT and in % of the field, against ArduPilot's fitness limit and
        MotionCal's magnitude variance limit (MAX_FIT_RMS_UT, MAX_MAGNITUDE_VARIANCE)."""
        self.refuse_if(
            not (fit_rms_uT <= MAX_FIT_RMS_UT and spread <= MAX_MAGNITUDE_VARIANCE),
            f"the corrected field is not one steady field: the fit's residual is {fit_rms_uT:.2f} µT "
            f"({100 * fit_rms_uT / max(field_uT, 1e-9):.1f} % of {field_uT:.1f} µT; ArduPilot refuses above "
            f"{MAX_FIT_RMS_UT} µT) and its strength varies by {100 * spread:.1f} % (MotionCal refuses above "
            f"{100 * MAX_MAGNITUDE_VARIANCE:.1f} %); move away from steel and magnets, turn slowly, and record again.",
        )
        return {"fit_rms_pct_of_field": 100 * fit_rms_uT / max(field_uT, 1e-9)}

    def tilt_2d(self, roll_rad: np.ndarray, pitch_rad: np.ndarray) -> float:
        """95th percentile of the tilt (deg); a 2-D method assumes the board stays level."""
        tilt = tilt_p95_deg(roll_rad, pitch_rad)
        self.refuse_if(
            tilt > MAX_TILT_2D_DEG,
            f"the board was tilted up to {tilt:.0f}° (a 2-D method like {self.method} tolerates "
            f"{MAX_TILT_2D_DEG:.0f}°); "
            "hold it level during the turn or use a tilt-compensated method (ellipsoid, joint).",
        )
        return tilt

    def level_turn(self, data) -> dict[str, float]:
        """The gates every 2-D method passes first (readings, turn coverage, tilt), as its quality entries."""
        quality = {"n_mag": self.readings(len(data))}
        quality["coverage_deg"], quality["max_gap_deg"] = self.coverage(data.yaw)
        quality["tilt_p95_deg"] = self.tilt_2d(data.roll, data.pitch)
        return quality

    def field_steady(self, spread: float) -> float:
        self.refuse_if(
            not np.isfinite(spread) or spread > MAX_FIELD_SPREAD,
            f"the corrected field strength varies by {100 * spread:.0f}% (at most {100 * MAX_FIELD_SPREAD:.0f}%), so "
            "the field is disturbed; move away from steel and magnets and turn again.",
        )
        return spread

    def bounds(self, problems: list[str]) -> float:
        """`problems`: one phrase per parameter outside its sane range (empty when the fit is sane)."""
        self.refuse_if(
            bool(problems),
            f"the {self.method} fit is outside its sane bounds ({'; '.join(problems)}); record a slower, fuller turn "
            "away from magnets, or try another method.",
        )
        return float(len(problems))


def turn_coverage(yaw_rad: np.ndarray) -> tuple[float, float]:
    """Degrees the rotation angle sweeps (at most 360) and the largest gap between directions seen."""
    if len(yaw_rad) < 2:
        return 0.0, 360.0
    yaw_deg = np.degrees(yaw_rad)
    swept = min(360.0, float(yaw_deg.max() - yaw_deg.min()))
    directions = np.sort(wrap_360(yaw_deg))
    gaps = np.diff(np.concatenate([directions, directions[:1] + 360.0]))
    return swept, float(gaps.max())


def inner_gap_deg(yaw_rad: np.ndarray) -> float:
    """The largest gap between directions seen inside the swept arc (the arc not turned through at all left out):
    for a full turn the largest gap, for a partial one the largest hole inside it."""
    if len(yaw_rad) < 2:
        return 360.0
    directions = np.sort(np.degrees(yaw_rad) - np.degrees(yaw_rad).min())
    swept = directions[-1]
    if swept >= 360.0:
        return turn_coverage(yaw_rad)[1]
    return float(np.max(np.diff(directions)))


def sphere_coverage(mag: np.ndarray) -> float:
    """Share of the 26 direction cells (`common.direction_cell`) that hold at least 0.5 % of the readings."""
    if len(mag) == 0:
        return 0.0
    counts = np.bincount(direction_cell(mag), minlength=len(DIRECTION_CELLS))
    return float(np.mean(counts >= 0.005 * len(mag)))


def tilt_p95_deg(roll_rad: np.ndarray, pitch_rad: np.ndarray) -> float:
    """95th percentile of the angle between the board's z axis and the vertical (deg)."""
    cos_tilt = np.cos(roll_rad) * np.cos(pitch_rad)
    return float(np.percentile(np.degrees(np.arccos(np.clip(cos_tilt, -1.0, 1.0))), 95))


def matrix_bound_problems(soft_iron: np.ndarray, field_uT: float) -> list[str]:
    """ArduPilot-style sanity bounds on a soft-iron matrix (scaled to unit determinant) and the field strength."""
    problems = []
    s = np.asarray(soft_iron, dtype=float)
    if not np.all(np.isfinite(s)):
        return ["the soft-iron matrix is not finite"]
    det = np.linalg.det(s)
    if det <= 0:
        return ["the soft-iron matrix is singular or flips an axis"]
    s = s / np.cbrt(det)
    diag = np.diag(s)
    if np.any(diag < 0.2) or np.any(diag > 5.0):
        problems.append(f"soft-iron diagonal {np.array2string(diag, precision=2)} outside 0.2-5")
    off = s[~np.eye(3, dtype=bool)]
    if np.any(np.abs(off) >= 1.0):
        problems.append("a soft-iron off-diagonal term of 1 or more")
    if not (5.0 <= field_uT <= 200.0):
        problems.append(f"field strength {field_uT:.1f} µT outside 5-200 µT")
    return problems


def unforced_reason(warnings: list[str]) -> str | None:
    """The refusal an unforced fit gives, from the warnings of the same fit forced (None: it passed every gate)."""
    return warnings[0].removeprefix(FORCED_PREFIX) if warnings else None
