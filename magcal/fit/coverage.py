"""Coverage of directions for 3-D fits, measured and reported the way MotionCal does.

MotionCal (quality.c, sphere_region) cuts the sphere into 100 regions of equal area: a cap of 1 region above
78.52° of latitude, a temperate band of 15 from 42.84° to 78.52°, a tropical band of 34 from the equator to 42.84°,
and the same mirrored below (each boundary is where sin(latitude) leaves the right share of the area: 1 %, 15 %,
34 %). Its gap error (quality_surface_gap_error) counts 1 per empty region, 0.2 per region with one reading and
0.01 per region with two; its "Send Cal" button stays off while that error is 15 or more (with the magnitude
variance under 4.5 %, the wobble under 4 % and the fit error under 5 %). Here the gate is the share of empty
regions, MAX_EMPTY_SHARE, with the gap error reported beside it.

The directions are those of the field in the board's frame after the calibration being judged (MotionCal's:
the corrected reading). A fit on readings that barely move puts its centre among them, where the noise then
seems to point every way; so when the gyro's own orientation is known, the corrected readings are rotated into
the gyro's reference frame, averaged to the one direction the field has there, and that direction is brought
back into the board's frame by each reading's rotation: the coverage is then what the board's turning showed, and
a board that barely turned covers one region however its fit came out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_EMPTY_SHARE = 0.15  # MotionCal's Send Cal gate: gap error under 15 (of 100 regions)
MIN_REGIONS = 5  # below this many occupied regions (a quarter turn spans about 5) the board barely turned: the
#   field's direction hardly changed, so no fit can tell the board's own iron from the field
_CAP_LAT = np.radians(78.52)
_TEMPERATE_LAT = np.radians(42.84)
BANDS = (  # (name, regions), from +z to -z; the board's z axis points down (FRD), so +z is the board's underside
    ("+z cap", 1), ("+z temperate", 15), ("+z tropic", 34), ("-z tropic", 34), ("-z temperate", 15), ("-z cap", 1))


@dataclass
class Gaps:
    """Which of MotionCal's 100 regions the field was seen from."""

    counts: np.ndarray  # (100,) readings per region

    @property
    def empty_share(self) -> float:
        return float(np.mean(self.counts == 0))

    @property
    def gap_error(self) -> float:
        """MotionCal's quality_surface_gap_error: 1 per empty region, 0.2 per single reading, 0.01 per pair."""
        return float(np.sum(self.counts == 0) + 0.2 * np.sum(self.counts == 1) + 0.01 * np.sum(self.counts == 2))

    @property
    def occupied(self) -> int:
        return int(np.sum(self.counts > 0))

    @property
    def passes(self) -> bool:
        return self.empty_share <= MAX_EMPTY_SHARE

    def by_band(self) -> list[tuple[str, int, int]]:
        """(band, empty regions, regions) from +z to -z."""
        out, start = [], 0
        for name, size in BANDS:
            out.append((name, int(np.sum(self.counts[start:start + size] == 0)), size))
            start += size
        return out

    def describe(self) -> str:
        """e.g. '46 of 100 direction regions empty (MotionCal's gate: at most 15); empty: +z cap 1/1, ...'"""
        empty = [f"{name} {n}/{size}" for name, n, size in self.by_band() if n]
        return (f"{int(np.sum(self.counts == 0))} of 100 direction regions empty (at most "
                f"{100 * MAX_EMPTY_SHARE:.0f} allowed, as MotionCal's gate; gap error {self.gap_error:.1f})"
                + (f"; empty: {', '.join(empty)}" if empty else ""))


def region(directions: np.ndarray) -> np.ndarray:
    """MotionCal's region (0..99) of each direction (n, 3), numbered from the +z cap down."""
    d = np.asarray(directions, dtype=float)
    latitude = np.pi / 2.0 - np.arctan2(np.hypot(d[:, 0], d[:, 1]), d[:, 2])
    longitude = np.arctan2(d[:, 1], d[:, 0]) + np.pi  # 0 .. 2 pi
    out = np.empty(len(d), dtype=int)
    bounds = [(latitude > _CAP_LAT, 0, 1), (latitude >= _TEMPERATE_LAT, 1, 15), (latitude >= 0.0, 16, 34),
              (latitude > -_TEMPERATE_LAT, 50, 34), (latitude >= -_CAP_LAT, 84, 15), (np.ones(len(d), bool), 99, 1)]
    done = np.zeros(len(d), dtype=bool)
    for inside, first, size in bounds:
        now = inside & ~done
        out[now] = first + np.minimum((longitude[now] / (2.0 * np.pi) * size).astype(int), size - 1)
        done |= now
    return out


def gaps(directions: np.ndarray) -> Gaps:
    if len(directions) == 0:
        return Gaps(np.zeros(100, dtype=int))
    return Gaps(np.bincount(region(directions), minlength=100))


def field_directions(data, corrected: np.ndarray) -> np.ndarray:
    """Unit directions of the field in the board's frame, one per reading, from a calibration's `corrected`
    field and, when the FitData has it, the gyro's orientation (see the module docstring)."""
    unit = corrected / np.maximum(np.linalg.norm(corrected, axis=1, keepdims=True), 1e-12)
    q = getattr(data, "orientation", None)
    if q is None or len(unit) == 0:
        return unit
    world = np.einsum("kij,kj->ki", q, unit).mean(axis=0)
    if not np.linalg.norm(world) > 1e-9:
        return unit
    d = np.einsum("kji,j->ki", q, world / np.linalg.norm(world))  # Q_k^T f
    return d / np.linalg.norm(d, axis=1, keepdims=True)
