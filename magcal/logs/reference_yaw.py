"""How well a calibration's headings agree with the autopilot's own yaw, where a log has one.

A flight log holds the autopilot's attitude (ArduPilot ATT, PX4 vehicle_attitude), which the reader delivers as
the columns ref_roll, ref_pitch, ref_yaw (degrees; NaN on rows without one). That yaw comes from the autopilot's
EKF, which fuses GPS velocity as well as the compass, so it is an external reference for a heading: not the
gyro-only track that magcal's own evidence uses. It is not independent of the compass, though: the vehicle flew
with its calibration in force, so the reference leans towards the flown calibration. That is why a log fit uses
it only to refuse a replacement that agrees with it clearly worse than the flown calibration
(`magcal.logs.flight_fit`), never to promote one.

The comparison, for each calibration:
- the reference is interpolated to the magnetometer rows (yaw unwrapped), only where a reference sample lies
  within MAX_GAP_S;
- the calibration's heading is tilt-compensated with the reference roll and pitch (a "2d" calibration's heading
  is its planar one), on level rows only: |roll| and |pitch| below LEVEL_DEG, where a heading means the same to
  every method and the vertical calibration matters least;
- one constant is taken out of (ref_yaw - heading). ArduPilot's and PX4's yaw is true heading, so the difference
  holds the declination, plus any fixed yaw between the compass and the vehicle (a mounting the calibration
  cannot know). When the declination is known (the World Magnetic Model at the log's GPS position, or
  --location), the constant is the declination, the same for every candidate, and the median of what remains
  shows the fixed mounting yaw (plus the calibration's own bias). When it is not known, each candidate's own
  circular mean is taken out, which also takes out the mounting yaw; that is weaker evidence, because a flight
  that holds one heading turns a calibration's heading error at that heading into a constant too, so the
  report says which constant it took. What remains is reported as its RMS and its median, in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from magcal.angles import circular_mean, wrap_180
from magcal.fit import evidence
from magcal.fit.judge import Scored, clearly_better

LEVEL_DEG = 10.0  # the bound the 2-D methods' tilt gate uses too (magcal.fit.quality.MAX_TILT_2D_DEG)
MAX_GAP_S = 1.0  # ArduPilot logs ATT at 10 Hz or more, PX4 vehicle_attitude at 50 Hz or more
MIN_LEVEL_ROWS = 100  # fewer level readings with a reference tell too little (the fits' own minimum, too)
BLOCKS = 24  # time blocks for the paired comparison, as magcal.fit.judge uses


@dataclass
class Reference:
    """The autopilot's attitude at the magnetometer rows that have one (degrees)."""

    rows: np.ndarray  # indices into the recording's magnetometer rows
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray  # continuous (unwrapped)
    level: np.ndarray  # bool, |roll| and |pitch| below LEVEL_DEG

    @property
    def n_level(self) -> int:
        return int(self.level.sum())


@dataclass
class Agreement:
    """One calibration's headings against the reference on the level rows."""

    n: int
    constant_deg: float  # taken out: declination plus any fixed mounting yaw
    rms_deg: float
    median_deg: float
    squares: np.ndarray  # per level row, for the paired comparison
    block: np.ndarray

    def summary(self) -> dict:
        return {"level_rows": self.n, "constant_deg": round(self.constant_deg, 2), "rms_deg": round(self.rms_deg, 2),
                "median_deg": round(self.median_deg, 2)}


def reference_of(rec) -> Reference | None:
    """The reference attitude at `rec`'s magnetometer rows, or None when the recording has no ref_yaw."""
    if "ref_yaw" not in rec.extra:
        return None
    yaw = np.asarray(rec.extra["ref_yaw"], dtype=float)
    roll = np.asarray(rec.extra.get("ref_roll", np.full(len(rec), np.nan)), dtype=float)
    pitch = np.asarray(rec.extra.get("ref_pitch", np.full(len(rec), np.nan)), dtype=float)
    have = np.isfinite(yaw) & np.isfinite(roll) & np.isfinite(pitch)
    if have.sum() < 2:
        return None
    t_ref = rec.t[have]
    t_mag = rec.t[rec.has_mag]
    # nearest reference sample on either side: a reading is used only when one lies within MAX_GAP_S
    after = np.clip(np.searchsorted(t_ref, t_mag), 1, len(t_ref) - 1)
    gap = np.minimum(np.abs(t_mag - t_ref[after - 1]), np.abs(t_ref[after] - t_mag))
    rows = np.flatnonzero((gap <= MAX_GAP_S) & (t_mag >= t_ref[0] - MAX_GAP_S) & (t_mag <= t_ref[-1] + MAX_GAP_S))
    if rows.size == 0:
        return None
    t = t_mag[rows]
    unwrapped = np.degrees(np.unwrap(np.radians(yaw[have])))
    r, p = np.interp(t, t_ref, roll[have]), np.interp(t, t_ref, pitch[have])
    return Reference(rows, r, p, np.interp(t, t_ref, unwrapped), (np.abs(r) < LEVEL_DEG) & (np.abs(p) < LEVEL_DEG))


def agreement(cal, mag_rows: np.ndarray, ref: Reference, declination_deg: float | None = None) -> Agreement | None:
    """`cal`'s headings of the magnetometer readings `mag_rows` (all of the recording's, raw) against `ref`, the
    constant taken out being `declination_deg` when given (else the candidate's own circular mean); None when
    there are fewer than MIN_LEVEL_ROWS level rows."""
    if ref.n_level < MIN_LEVEL_ROWS:
        return None
    pick = ref.rows[ref.level]
    heading = cal.heading(mag_rows[pick], np.radians(ref.roll[ref.level]), np.radians(ref.pitch[ref.level]))
    return headings_agreement(heading, ref, declination_deg)


def headings_agreement(heading_level: np.ndarray, ref: Reference,
                       declination_deg: float | None = None) -> Agreement | None:
    """A heading series (degrees, one per level reference row, as `agreement` computes it) against `ref`."""
    if ref.n_level < MIN_LEVEL_ROWS:
        return None
    diff = wrap_180(ref.yaw[ref.level] - heading_level)
    if declination_deg is not None:
        constant = float(declination_deg)
    else:
        try:
            constant = float(wrap_180(circular_mean(diff)))
        except ValueError:  # differences spread evenly round the circle: nothing agrees at all
            constant = 0.0
    left = wrap_180(diff - constant)
    n = len(left)
    block = np.minimum((np.arange(n) * BLOCKS) // n, BLOCKS - 1)
    return Agreement(n, constant, float(np.sqrt(np.mean(left ** 2))), float(np.median(left)), left ** 2, block)


def constant_text(declination_deg: float | None) -> str:
    """What the constant taken out is, for a report."""
    return ("the declination (World Magnetic Model)" if declination_deg is not None else
            "each candidate's own mean difference (declination unknown)")


def clearly_worse(candidate: Agreement, incumbent: Agreement) -> tuple[bool, float]:
    """The candidate agrees with the reference clearly worse than the incumbent: the paired block test of
    magcal.fit.judge (EVIDENCE SIGNIFICANCE standard errors), with the roles swapped. Returns (worse, z)."""
    ones = np.ones(candidate.n)
    worse, z = clearly_better(Scored(incumbent.squares, ones, incumbent.block),
                              Scored(candidate.squares, ones, candidate.block))
    return worse, z


SIGNIFICANCE = evidence.SIGNIFICANCE
