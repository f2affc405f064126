"""devices.mavlink.orientation against simulated turns (devices.simulated) of a compass mounted as ArduPilot's and PX4's
rotation enums say: upside down, on its side and turned 90° in yaw are found, a right mount agrees."""

import numpy as np
import pytest

from devices.mavlink.rotations import ARDUPILOT_ROTATIONS, PX4_ROTATIONS, ardupilot_rotation, euler_matrix
from devices.simulated.board import SimulatedSource, VirtualHand, parse_script
from devices.simulated.simulate import BoardSimulator
from devices.mavlink.orientation import detect


def _turn(seed=0, script="still:3,turn:360:15,still:3"):
    sim = BoardSimulator("A", seed=seed, rate_hz=50, mag_rate_hz=50)
    now = [0.0]
    hand = VirtualHand(sim.script, lambda: now[0], parse_script(script))
    source = SimulatedSource(sim, hand)
    now[0] = 30.0
    t, _, gyro, mag = source.read_until(30.0)
    return t, gyro, mag


@pytest.fixture(scope="module")
def turn():
    return _turn()


@pytest.mark.parametrize("mounted", [8, 2, 16, 6, 12])   # ROLL_180 (upside down), YAW_90, ROLL_90, YAW_270, PITCH_180
def test_a_misturned_compass_is_found_with_the_value_that_fixes_it(turn, mounted):
    t, gyro, mag = turn
    reported = mag @ ardupilot_rotation(mounted)   # the sensor's reading (Rᵀ m) taken as if mounted as ROTATION_NONE
    found = detect(t, gyro, reported, current=0)
    assert not found.agrees and found.candidates[0] == mounted, found.candidates
    assert f"set COMPASS_ORIENT to {mounted}" in found.sentence("COMPASS_ORIENT")


def test_a_right_mount_agrees_and_the_current_value_is_taken_into_account(turn):
    t, gyro, mag = turn
    assert detect(t, gyro, mag, current=0).agrees
    # read through CAL_MAG0_ROT = 4 (yaw 180) on PX4 while really mounted so: the driver's body frame is right
    found = detect(t, gyro, mag, current=4, table=PX4_ROTATIONS)
    assert found.candidates[0] == 4 and found.agrees
    assert "turns as CAL_MAG0_ROT = 4 says" in found.sentence("CAL_MAG0_ROT")


def test_the_tables_share_values_up_to_40_and_rotations_are_proper():
    assert ARDUPILOT_ROTATIONS[:38] == PX4_ROTATIONS[:38] and ARDUPILOT_ROTATIONS[39:41] == PX4_ROTATIONS[39:41]
    for table in (ARDUPILOT_ROTATIONS, PX4_ROTATIONS):
        for angles in table:
            r = euler_matrix(*angles)
            assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.linalg.det(r) == pytest.approx(1.0)


def test_too_few_readings_is_one_error():
    with pytest.raises(ValueError, match="too few magnetometer readings"):
        detect(np.arange(5.0), np.zeros((5, 3)), np.ones((5, 3)))
