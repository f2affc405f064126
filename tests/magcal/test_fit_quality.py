"""Each quality gate refuses what it should, with a sentence that says why, and only warns when forced."""

import numpy as np
import pytest

from devices.simulated import simulate
from magcal.errors import CalibrationRefused
from magcal.fit import fit
from magcal.fit.common import FitData
from magcal.fit.preparation import prepare
from magcal.fit.quality import Gates, matrix_bound_problems, tilt_p95_deg, turn_coverage
from magcal.fit import conventional, ellipsoid, joint
from magcal.recording import Recording


@pytest.fixture(scope="module")
def turn_b():
    sim = simulate("B", seed=4)
    return Recording.from_columns(sim.columns, sim.metadata)


def test_turn_coverage_measures_sweep_and_gap():
    yaw = np.radians(np.linspace(0, 359, 360))
    assert turn_coverage(yaw) == pytest.approx((359.0, 1.0))
    half = np.radians(np.linspace(0, 180, 181))
    assert turn_coverage(half) == pytest.approx((180.0, 180.0))


def test_a_half_turn_is_refused(turn_b):
    half = turn_b.select(turn_b.t < float(turn_b.metadata["turn_start_s"]) + 12.0)
    with pytest.raises(CalibrationRefused, match=r"the turn covers only \d+° \(a full circle, 330°, calibrates "
                                                 r"fully, and at least 270° the hard iron and gains alone\)"):
        fit(half, "joint")


def test_a_gap_in_direction_is_refused_and_forced_past(turn_b):
    data = prepare(turn_b)
    direction = np.degrees(data.yaw) % 360
    gapped = data.subset(~((direction > 100) & (direction < 160)))
    with pytest.raises(CalibrationRefused, match=r"leave a 6\d° gap in direction"):
        conventional.fit_from_data(gapped)
    result = conventional.fit_from_data(gapped, force=True)
    assert any("gap in direction" in w for w in result.warnings)


def test_too_few_readings_are_refused(turn_b):
    data = prepare(turn_b)
    sparse = data.subset(np.arange(0, len(data), 40))
    with pytest.raises(CalibrationRefused, match=r"only \d+ magnetometer readings \(100 needed"):
        joint.fit_from_data(sparse)


def test_2d_methods_refuse_a_tilted_board_and_tilt_methods_do_not(turn_b):
    data = prepare(turn_b)
    tilted = FitData.build(data.t, data.mag, data.roll + np.radians(25), data.pitch, data.yaw)
    assert tilt_p95_deg(tilted.roll, tilted.pitch) > 20
    for method in ("conventional", "linear", "sinusoidal"):
        from magcal.fit import DATA_FITS

        with pytest.raises(CalibrationRefused, match=r"tilted up to \d+° \(a 2-D method like \w+ tolerates 10°\)"):
            DATA_FITS[method](tilted)
    joint.fit_from_data(data)  # the level turn passes


def test_a_disturbed_field_is_refused(turn_b):
    data = prepare(turn_b)
    mag = data.mag.copy()
    mag[::5] *= 2.2  # every 5th reading sees a strong magnet
    with pytest.raises(CalibrationRefused, match=r"field strength varies by \d+% \(at most 35%\)"):
        conventional.fit_from_data(FitData.build(data.t, mag, data.roll, data.pitch, data.yaw))


def test_a_flat_turn_is_refused_by_the_ellipsoid_and_forced_it_falls_back(turn_b):
    data = prepare(turn_b)
    with pytest.raises(CalibrationRefused, match="lie nearly in one plane"):
        ellipsoid.fit_from_data(data)
    forced = ellipsoid.fit_from_data(data, force=True)
    assert forced.calibration.hard_iron[2] == 0.0  # a flat turn cannot see the vertical hard iron
    assert forced.warnings and "one plane" in forced.warnings[0]


def test_bounds_follow_ardupilot():
    assert matrix_bound_problems(np.eye(3), 48.0) == []
    assert "outside 0.2-5" in matrix_bound_problems(np.diag([8.0, 0.25, 0.5]), 48.0)[0]
    off = np.array([[1.0, 1.2, 0.0], [1.2, 2.0, 0.0], [0.0, 0.0, 1.0]])
    assert any("off-diagonal" in p for p in matrix_bound_problems(off, 48.0))
    assert "field strength 300.0 µT" in matrix_bound_problems(np.eye(3), 300.0)[0]
    flipped = np.diag([1.0, 1.0, -1.0])
    assert matrix_bound_problems(flipped, 48.0) == ["the soft-iron matrix is singular or flips an axis"]


def test_bound_gate_refuses_and_forced_warns():
    gates = Gates("ellipsoid")
    with pytest.raises(CalibrationRefused, match=r"^the ellipsoid fit is outside its sane bounds \(x too big\)"):
        gates.bounds(["x too big"])
    forced = Gates("ellipsoid", force=True)
    assert forced.bounds(["x too big"]) == 1.0 and forced.warnings[0].startswith("forced past a quality gate")


def test_impossible_fit_is_refused_even_when_forced():
    with pytest.raises(CalibrationRefused, match="cannot give a calibration"):
        Gates("joint", force=True).impossible("mirrored")
