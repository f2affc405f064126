"""Fits on real recordings (fixtures/real, excerpts of the Inria and BROAD data sets; README there).

Bounds are what was measured on these files with margin: they hold for this code, and a change that makes a
real recording fit worse fails here."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from magcal.angles import wrap_180
from magcal.errors import CalibrationRefused
from magcal.fit import DATA_FITS, fit, prepare
from magcal.fit.quality import turn_coverage
from magcal.recording import read_recording

REAL = Path(__file__).resolve().parents[2] / "fixtures" / "real"
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))


def test_a_phone_without_a_still_period_is_fitted():
    """Nexus 5 calibration recording: no still period, 3-D waving. The data set's own ellipsoid fit gives
    centre (-55.77, 58.75, -409.31) µT; field 46.9 µT (sphere fit)."""
    result = fit(read_recording(REAL / "nexus5_dist_calib.csv"))
    assert result.method == "ellipsoid"
    assert result.gyro_bias.source == "consistency"
    assert np.abs(result.calibration.hard_iron - [-55.77, 58.75, -409.31]).max() < 1.0  # measured 0.1
    assert abs(result.calibration.field_uT - 46.9) < 1.5  # measured 47.1


def test_a_phone_calibration_gives_the_heading_on_its_walk():
    """iPhone 5: fitted on its calibration recording, applied to the first minute of the walk; vqf's filter
    with this calibration measured 2.6 deg RMS against motion capture (the data set's ellipsoid + vqf: 8.5 on the
    whole walk)."""
    from heading import vqf_heading  # bench/heading.py

    cal = fit(read_recording(REAL / "iphone5_sphere_calib.csv")).calibration
    test = read_recording(REAL / "iphone5_sphere_test_excerpt.csv")
    truth = np.loadtxt(REAL / "iphone5_sphere_truth_excerpt.csv", delimiter=",", skiprows=1)
    heading = vqf_heading(test, cal)
    idx = np.searchsorted(test.t, truth[:, 0])
    assert np.allclose(test.t[idx], truth[:, 0], atol=1e-6)
    assert np.sqrt(np.mean(wrap_180(heading[idx] - truth[:, 1]) ** 2)) < 4.0


@pytest.mark.slow
def test_an_already_calibrated_board_past_a_magnet_keeps_its_calibration():
    """BROAD trial 30: the board's magnetometer is calibrated by the data set's authors; a magnet in the room
    pulls every fit (an ellipsoid on this window makes the rest of the trial 8.5 deg worse with vqf)."""
    rec = read_recording(REAL / "broad30_magnet_calib.csv")
    result = fit(rec)
    assert result.method == "identity"
    assert "kept the current one" in result.reason


def test_3d_motion_needs_no_full_yaw_turn_but_the_soft_iron_needs_most_directions():
    """The same window turns only about 156 deg in yaw, but tumbles the board in 3-D: the gates judge the sphere
    of directions, not the turn. It shows the field from barely half of MotionCal's 100 regions: the
    magnetometer-only ellipsoid is refused with the gaps shown; the joint fit, whose gyro sees the rotations and
    whose readings are mostly level, fits it as a level turn and reports the same gaps."""
    data = prepare(read_recording(REAL / "broad30_magnet_calib.csv"))
    assert turn_coverage(data.yaw)[0] < 330.0
    with pytest.raises(CalibrationRefused, match=r"of 100 direction regions empty \(at most 15 allowed"):
        DATA_FITS["ellipsoid"](data)
    joint = DATA_FITS["joint"](data)
    assert joint.quality["spread_ratio"] >= 0.25 and joint.quality["direction_regions_empty"] > 0.15
