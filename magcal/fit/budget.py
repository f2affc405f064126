"""The reading budget: which readings the iterative fits see, chosen by coverage, a bounded number of them.

A calibration is determined by the directions the field was seen from, not by how long the board lingered at
each: a thousand readings at one heading say what ten do. So the fits see a bounded set of readings spread over
what the motion covered, the way the field's best tools do:

- ArduPilot's CompassCalibrator (libraries/AP_Compass/CompassCalibrator.cpp, accept_sample) keeps a sample only
  if it lies at least 2 sin(theta / 2) of the field radius from every kept one, theta the angle between the
  closest vertices of a triangulated sphere with COMPASS_CAL_NUM_SAMPLES = 300 vertices, and fits those 300;
- MotionCal (magcal.c, imuread.h) keeps MAGBUFFSIZE = 650 readings, dropping one of the closest pair when full.

Here, with the whole recording at hand, the same spacing is a partition: under 3-D motion, equal-area cells on
the sphere of the field's directions seen from the board (DIRECTION_CELLS of them, ArduPilot's 300; cells of
about ArduPilot's spacing); on a level turn, where the direction is the yaw, YAW_BINS bins of the gyro's
rotation angle. Each cell keeps at most PER_CELL readings, spread evenly over the time it was visited (the
joint fit's gyro terms, the start heading and any drift, are seen over time, not over directions). A cell
visited once keeps that one reading; a cell never visited keeps none, so a partial motion gives a smaller
budget, never a made-up one. The cost of a fit then no longer grows with the recording's length; choosing the
budget is one pass over the readings (O(N)).
"""

from __future__ import annotations

import numpy as np

DIRECTION_CELLS = 300  # ArduPilot's COMPASS_CAL_NUM_SAMPLES
YAW_BINS = 180  # 2 degrees of a level turn each: a third of a degree of heading error over a bin is far below noise
PER_CELL = 2  # readings kept per cell, spread in time: ~600 readings for a covered sphere, ~360 for one turn


def _band_layout(cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Bands of equal height in latitude, each cut into longitude cells in proportion to its area (the band's
    share of z = sin latitude, Archimedes), so that the cells have about equal areas and are about square:
    returns the bands' edges in z and the number of cells in each, `cells` in all (about)."""
    n_bands = max(2, int(round(np.sqrt(cells * np.pi) / 2.0)))
    edges = np.sin(np.linspace(-np.pi / 2.0, np.pi / 2.0, n_bands + 1))
    edges[0], edges[-1] = -1.0, 1.0
    per_band = np.maximum(1, np.round(cells * np.diff(edges) / 2.0)).astype(int)
    return edges, per_band


_EDGES, _PER_BAND = _band_layout(DIRECTION_CELLS)
_BAND_START = np.concatenate([[0], np.cumsum(_PER_BAND)[:-1]])


def direction_cells(directions: np.ndarray) -> np.ndarray:
    """The equal-area cell (0 .. DIRECTION_CELLS-ish - 1) of each unit direction (n, 3)."""
    z = np.clip(directions[:, 2], -1.0, 1.0)
    band = np.clip(np.searchsorted(_EDGES, z, side="right") - 1, 0, len(_PER_BAND) - 1)
    longitude = np.arctan2(directions[:, 1], directions[:, 0]) + np.pi  # 0 .. 2 pi
    column = np.minimum((longitude / (2.0 * np.pi) * _PER_BAND[band]).astype(int), _PER_BAND[band] - 1)
    return _BAND_START[band] + column


def n_direction_cells() -> int:
    return int(_PER_BAND.sum())


def spread_in_cells(cell: np.ndarray, per_cell: int = PER_CELL) -> np.ndarray:
    """Indices (ascending, i.e. in time order) of at most `per_cell` readings of each cell, spread evenly over
    the readings of the cell in time: for a cell with n readings, those at ranks round((j + 0.5) n / k)."""
    order = np.argsort(cell, kind="stable")  # stable: time order inside each cell
    sorted_cells = cell[order]
    starts = np.flatnonzero(np.r_[True, sorted_cells[1:] != sorted_cells[:-1]])
    counts = np.diff(np.r_[starts, len(cell)])
    keep = np.minimum(counts, per_cell)
    owner = np.repeat(np.arange(len(starts)), keep)
    j = np.arange(len(owner)) - np.repeat(np.cumsum(keep) - keep, keep)
    rank = np.floor((j + 0.5) * counts[owner] / keep[owner]).astype(int)
    return np.sort(order[starts[owner] + rank])


def yaw_budget(yaw_rad: np.ndarray, bins: int = YAW_BINS, per_cell: int = PER_CELL) -> np.ndarray:
    """The budget of a level turn: at most `per_cell` readings per 360/`bins` degrees of the rotation angle."""
    cell = np.floor(np.mod(np.degrees(yaw_rad), 360.0) / (360.0 / bins)).astype(int) % bins
    return spread_in_cells(cell, per_cell)


def sphere_budget(mag: np.ndarray, centre: np.ndarray, per_cell: int = PER_CELL) -> np.ndarray:
    """The budget of 3-D motion: at most `per_cell` readings per equal-area cell of the direction of mag - centre
    (`centre` the hard iron, or the best guess of it so far)."""
    d = np.asarray(mag, dtype=float) - centre
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return spread_in_cells(direction_cells(d), per_cell)


def bounding_centre(mag: np.ndarray) -> np.ndarray:
    """The centre of the readings' bounding box, robust to a few glitches (the 0.5 and 99.5 percentiles)."""
    lo, hi = np.percentile(mag, [0.5, 99.5], axis=0) if len(mag) >= 200 else (mag.min(axis=0), mag.max(axis=0))
    return (lo + hi) / 2.0


def choose(data, flat: bool) -> np.ndarray:
    """The budget of a FitData: yaw bins on a level turn (`flat`), direction cells otherwise."""
    if flat:
        return yaw_budget(data.yaw)
    return sphere_budget(data.mag, bounding_centre(data.mag))
