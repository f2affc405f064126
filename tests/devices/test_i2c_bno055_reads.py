"""A BNO055 on a host that cannot follow its clock stretching (the Raspberry Pi's hardware I2C): the documented
symptom is wrong bits with no error (i2c-bus doc/raspberry-pi-software-i2c.md), so the driver re-reads the same
data to tell a flipped bit, and refuses readings no board gives (stuck, or a gravity or field no board reads)."""

import numpy as np
import pytest

from devices.errors import DeviceError
from devices.i2c import open_i2c_board
from devices.simulated.simulate import simulate
from tests.doubles.i2c_chips import FakeBNO055, FakeClock, FakeI2CBus, recording_scene

PI_BUS = "bcm2835 (i2c@7e804000)"
COLUMNS = ("t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz")


def turn_scene(**options):
    sim = simulate("A", seed=4, still_s=2.0, turn_s=6.0)
    columns = {k: np.array(sim.columns[k], dtype=float) for k in COLUMNS}
    for key, value in options.items():
        columns[key] = value(columns[key])
    return recording_scene(columns), columns


def bno_bus(scene, corruption=(0, 1), seed=0):
    bus = FakeI2CBus(FakeClock(), adapter_name=PI_BUS, stretch_corruption=corruption, seed=seed)
    bus.attach(FakeBNO055(scene))
    return bus


def read(board, n):
    samples = []
    while len(samples) < n:
        samples += board.read_samples(timeout=1.0)
    return samples


def test_flipped_bits_are_read_again_and_never_reach_a_sample():
    scene, columns = turn_scene()
    bus = bno_bus(scene, corruption=(1, 25))   # one read in 25 comes back with a bit flipped, acknowledged
    with open_i2c_board(bus, clock=bus.clock, eeprom=False) as board:
        board.start_stream()
        samples = read(board, 400)
        chip = board.imu
    assert bus.corrupted > 20 and chip.corrected_reads >= 0.8 * bus.corrupted / 2
    accel = np.array([s.accel for s in samples])
    # a flipped bit moves a value by a power of two LSB (up to 327 m/s²): none got through
    assert np.all(np.abs(np.linalg.norm(accel, axis=1) - 9.8) < 3.0)
    jumps = np.abs(np.diff(accel, axis=0)).max()
    assert jumps < 2.0


def test_every_read_wrong_is_one_sentence_with_the_i2c_gpio_remedy():
    scene, _ = turn_scene()
    bus = bno_bus(scene, corruption=(1, 1))
    with pytest.raises(DeviceError, match=r"dtoverlay=i2c-gpio"):
        with open_i2c_board(bus, clock=bus.clock, eeprom=False) as board:
            board.start_stream()
            read(board, 200)


def test_stuck_readings_are_refused():
    scene, _ = turn_scene()
    bus = bno_bus(scene)
    frozen = {}
    original = bus._maybe_corrupt

    def stuck(device, data):   # the bus hands back the same bytes for every data read (SDA stuck, chip hung)
        data = original(device, data)
        if len(data) != 18 or not any(data):
            return data
        return frozen.setdefault("data", data)

    bus._maybe_corrupt = stuck
    with pytest.raises(DeviceError, match=r"repeats the same readings to the last bit .* stuck"):
        with open_i2c_board(bus, clock=bus.clock, eeprom=False) as board:
            board.start_stream()
            read(board, 200)


def test_a_gravity_no_board_reads_is_refused_with_the_remedy():
    scene, _ = turn_scene(az=lambda v: v * 3.0)   # every accel z reads three times what it is
    bus = bno_bus(scene)
    with pytest.raises(DeviceError, match=r"reads gravity as 29\.\d m/s².*i2c-gpio"):
        with open_i2c_board(bus, clock=bus.clock, eeprom=False) as board:
            board.start_stream()
            read(board, 300)
