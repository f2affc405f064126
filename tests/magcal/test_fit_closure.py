"""Closure of the turn: the gyro's drift between the opening and closing stills, seen by the magnetometer."""

import numpy as np
import pytest

from magcal.angles import wrap_180, wrap_360
from magcal.evaluate import simulated, turn_mask
from magcal.fit.registry import RECORDING_FITS
from magcal.fit.closure import drift_rate, end_stills, still_mask

RNG = np.random.default_rng(5)


def turn(drift_deg_s=0.2, total_deg=360.0, still_s=3.0, turn_s=24.0, rate_hz=50.0, start_deg=70.0):
    """(t, yaw_rad as a drifting gyro sees it, true heading deg) of still - one turn - still."""
    t = np.arange(0.0, 2 * still_s + turn_s, 1.0 / rate_hz)
    progress = np.clip((t - still_s) / turn_s, 0.0, 1.0)
    true_turn = total_deg * (0.5 - 0.5 * np.cos(np.pi * progress))  # gentle start and stop
    sway = 0.3 * np.sin(2 * np.pi * 0.7 * t)  # a hand is never quite still
    heading = wrap_360(start_deg + true_turn + sway + RNG.normal(0, 0.5, t.size))
    yaw = np.radians(true_turn + sway + drift_deg_s * t)
    return t, yaw, heading


def test_the_stills_at_both_ends_are_found():
    t, yaw, _ = turn()
    first, last = end_stills(t, yaw)
    # the turn starts and stops gently, so each still reaches about 0.7 s into it
    assert t[first[-1]] == pytest.approx(3.5, abs=0.5) and t[last[0]] == pytest.approx(26.5, abs=0.5)
    assert still_mask(t, yaw)[[0, -1]].all()


@pytest.mark.parametrize("drift", [-0.4, 0.0, 0.25])
def test_drift_rate_is_recovered(drift):
    t, yaw, heading = turn(drift_deg_s=drift)
    assert np.degrees(drift_rate(t, yaw, heading)) == pytest.approx(drift, abs=0.02)


def test_no_drift_without_a_closing_still():
    t, yaw, heading = turn()
    cut = t < 20.0  # the recording ends while the board is still turning
    assert drift_rate(t[cut], yaw[cut], heading[cut]) is None


def test_no_drift_when_the_stills_face_different_ways():
    t, yaw, heading = turn(total_deg=420.0)  # over-turned by 60 degrees: the two stills do not see the same iron
    assert drift_rate(t, yaw, heading) is None


def test_no_drift_when_the_closure_is_too_large_to_be_drift():
    t, yaw, heading = turn(drift_deg_s=1.5)  # 45 degrees over the recording: a disturbance or a bad track
    assert drift_rate(t, yaw, heading) is None


def test_joint_takes_the_drift_out_of_a_hand_swayed_turn():
    # seed 7 at place A: the hand swayed in yaw during the stills, the filter's bias took it in and its yaw
    # drifts 11.4 degrees over the turn; the closure measures -11.6 and the fit's gyro line stays within 3 degrees
    rec = simulated("A", 7)
    result = RECORDING_FITS["joint"](rec)
    truth = rec.extra["heading_true"][rec.has_mag]
    error = wrap_180(result.gyro_heading - truth)[turn_mask(rec)]
    assert result.quality["gyro_drift_deg_per_min"] == pytest.approx(-11.4 * 60 / 24, abs=2.0)
    assert np.sqrt(np.mean(error**2)) < 3.5
