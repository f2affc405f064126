"""auto: picks from evidence in the recording, says why, and never looks at truth columns."""

from pathlib import Path

import numpy as np
import pytest

from devices.simulated import simulate
from magcal.errors import CalibrationRefused
from magcal.fit import fit
from magcal.recording import Recording, read_recording

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "broad" / "broad_36_magnet_on_28s.csv"


@pytest.mark.slow
def test_auto_explains_its_pick_and_ignores_truth_columns():
    sim = simulate("C", seed=3)
    rec = Recording.from_columns(sim.columns, sim.metadata)
    result = fit(rec)
    assert result.method in ("joint", "ellipsoid", "sinusoidal", "linear", "conventional")
    assert result.reason.startswith(f"{result.method}: its calibration followed the gyro best")
    assert "refused by the gates: ellipsoid" in result.reason  # a flat turn
    blind = Recording(rec.t, rec.accel, rec.gyro, rec.mag, extra={}, metadata={})
    again = fit(blind)
    assert again.method == result.method
    assert np.array_equal(again.heading, result.heading)


def test_auto_refuses_when_every_method_refuses():
    sim = simulate("A", seed=0)
    rec = Recording.from_columns(sim.columns, sim.metadata)
    quarter = rec.select(rec.t < float(rec.metadata["turn_start_s"]) + 6.0)
    with pytest.raises(CalibrationRefused, match="no method can calibrate this recording; joint: the turn covers only"):
        fit(quarter)


def test_auto_takes_a_tilt_method_on_full_3d_rotations():
    rec = read_recording(FIXTURE)
    result = fit(rec)
    assert result.method in ("joint", "ellipsoid")
    assert "conventional" in result.reason and "linear" in result.reason  # refused: the board was tilted
