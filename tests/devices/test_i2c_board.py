"""The I2C Board end to end on fake buses: detection, scan, body-frame mapping, streaming, offset registers."""

import math
import time

import pytest

from devices.errors import BoardRejected, DeviceDisconnected, DeviceError
from devices.i2c import ChipMismatch, open_i2c_board, scan
from devices.i2c.board import SystemClock
from devices.simulated import simulate
from firmware_protocol.errors import ErrorCode
from firmware_protocol.record import CalibrationRecord
from tests.doubles.i2c_chips import (
    FakeAK09916,
    FakeAK8963,
    FakeClock,
    FakeI2CBus,
    FakeICM20948,
    FakeMPU9250,
    constant_scene,
    fake_board,
    recording_scene,
)  # fmt: skip

G = 9.80665
LSB = {  # body-frame quantisation step per chip (the profiles are signed permutations)
    "mpu9250": (G / 8192, math.radians(1 / 65.5), 0.15 * 1.25),
    "icm20948": (G / 8192, math.radians(1 / 65.5), 0.15),
    "bno055": (0.01, 1 / 900, 1 / 16),
    "lsm6dsox+lis3mdl": (0.122e-3 * G, math.radians(17.5e-3), 100 / 6842),
    "lsm6ds33+lis2mdl": (0.122e-3 * G, math.radians(17.5e-3), 0.15),
}


def _collect(board, n):
    samples = []
    while len(samples) < n:
        got = board.read_samples(timeout=1.0)
        assert got, "the board stopped producing samples"
        samples += got
    return samples


def _within(actual, expected, lsb):
    return all(abs(a - e) <= lsb * 0.5 + 1e-9 for a, e in zip(actual, expected))


@pytest.fixture(scope="module")
def short_turn():
    return simulate("B", seed=4, still_s=0.3, turn_s=3.0)


@pytest.mark.parametrize("chip", sorted(LSB))
def test_simulated_recording_comes_back_in_body_frame_within_quantisation(chip, short_turn):
    rig = fake_board(chip, recording_scene(short_turn.columns))
    imu_fake = next(iter(rig.chips.values()))
    mag_fake = list(rig.chips.values())[-1]
    with rig.open() as board:
        board.start_stream()
        imu_start, mag_start = len(imu_fake.history), len(mag_fake.history)   # loads from here on are the stream's
        samples = _collect(board, 250)
        assert board.dropped_samples == 0
    a_lsb, g_lsb, m_lsb = LSB[chip]
    loaded = [entry for entry in imu_fake.history[imu_start:] if "accel" in entry[1]][:len(samples)]
    assert len(loaded) == len(samples)
    for sample, (_, truth) in zip(samples, loaded):  # each chip sample read once, in order, none repeated
        assert _within(sample.accel, truth["accel"], a_lsb)
        assert _within(sample.gyro, truth["gyro"], g_lsb)
    mags = [s.mag for s in samples if s.mag is not None]
    mag_truth = [entry[1]["mag"] for entry in mag_fake.history[mag_start:] if "mag" in entry[1]]
    assert len(mags) >= 20
    for mag, truth in zip(mags, mag_truth):
        assert _within(mag, truth, m_lsb)
    times = [s.t for s in samples]
    assert all(b > a for a, b in zip(times, times[1:]))
    assert times[-1] == pytest.approx(len(samples) / board.info.rates_hz["accel"], rel=0.05)


def _chip_frame_rig(imu_cls, ak_cls, accel, gyro, mag):
    """Fakes fed in their own chip axes (no profile involved), to check the driver's mapping independently."""
    bus = FakeI2CBus(FakeClock())
    imu = bus.attach(imu_cls(constant_scene(accel, gyro, mag)))
    bus.attach(ak_cls(imu, constant_scene(accel, gyro, mag)))
    return bus


def _first_full_sample(board):
    board.start_stream()
    for sample in _collect(board, 5):
        if sample.mag is not None:
            return sample
    raise AssertionError("no magnetometer reading")


def test_mpu9250_and_ak8963_axes_map_to_frd():
    # Chip face up: accel reads +g on chip z. AK8963 axes: x = accel y, y = accel x, z = -accel z.
    bus = _chip_frame_rig(FakeMPU9250, FakeAK8963, (1.0, 2.0, G), (0.1, 0.2, 0.3), (10.0, 20.0, 30.0))
    with open_i2c_board(bus, clock=bus.clock) as board:
        s = _first_full_sample(board)
    assert _within(s.accel, (1.0, -2.0, -G), G / 8192)           # level and still: about (0, 0, -9.81)
    assert _within(s.gyro, (0.1, -0.2, -0.3), math.radians(1 / 65.5))
    # mag chip (10, 20, 30) -> MPU axes (20, 10, -30) -> body (20, -10, 30)
    assert _within(s.mag, (20.0, -10.0, 30.0), 0.15 * 1.25)


def test_icm20948_ak09916_axes_map_to_frd():
    # AK09916 axes: x = accel x, y = -accel y, z = -accel z, so its frame is already x fwd, y right, z down.
    bus = _chip_frame_rig(FakeICM20948, FakeAK09916, (1.0, 2.0, G), (0.1, 0.2, 0.3), (10.0, 20.0, 30.0))
    with open_i2c_board(bus, clock=bus.clock) as board:
        s = _first_full_sample(board)
    assert _within(s.accel, (1.0, -2.0, -G), G / 8192)
    assert _within(s.mag, (10.0, 20.0, 30.0), 0.15)


def test_profile_override_string_and_dict():
    bus = _chip_frame_rig(FakeMPU9250, FakeAK8963, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (10.0, 20.0, 30.0))
    with open_i2c_board(bus, clock=bus.clock, profile="x=-y,y=x,z=z") as board:
        s = _first_full_sample(board)
    assert _within(s.accel, (-2.0, 1.0, 3.0), G / 8192)
    assert _within(s.mag, (-10.0, 20.0, -30.0), 0.15 * 1.25)     # MPU axes (20, 10, -30) through the same map
    bus = _chip_frame_rig(FakeMPU9250, FakeAK8963, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (10.0, 20.0, 30.0))
    with open_i2c_board(bus, clock=bus.clock, profile={"mag": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}) as board:
        s = _first_full_sample(board)
    assert _within(s.accel, (1.0, -2.0, -3.0), G / 8192)
    assert _within(s.mag, (10.0, 20.0, 30.0), 0.15 * 1.25)
    bus = _chip_frame_rig(FakeMPU9250, FakeAK8963, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (10.0, 20.0, 30.0))
    with open_i2c_board(bus, clock=bus.clock, axes="imu:x=x,y=y,z=z;mag:x=-x,y=-y,z=z", rate=200) as board:
        s = _first_full_sample(board)
        assert board.info.rates_hz["accel"] == 200.0
    assert _within(s.accel, (1.0, 2.0, 3.0), G / 8192)
    assert _within(s.mag, (-10.0, -20.0, 30.0), 0.15 * 1.25)
    with pytest.raises(DeviceError, match="mirrors"):
        open_i2c_board(bus, clock=bus.clock, profile="x=y,y=x,z=z")
    with pytest.raises(DeviceError, match="not both"):
        open_i2c_board(bus, clock=bus.clock, profile="x=x,y=-y,z=-z", axes="x=x,y=-y,z=-z")


def test_open_by_name_refuses_another_chip_and_empty_bus():
    rig = fake_board("icm20948")
    with pytest.raises(ChipMismatch, match="0x68 does not identify as MPU-9250.*reads 0x00 where MPU-9250 reads 0x71"):
        rig.open(chip="mpu9250", address=0x68)
    with pytest.raises(DeviceError, match="No supported IMU"):
        open_i2c_board(FakeI2CBus(), clock=FakeClock())
    with pytest.raises(DeviceError, match="Unknown I2C chip"):
        rig.open(chip="mpu6050")
    with pytest.raises(DeviceError, match="magnetometer only"):
        rig.open(chip="lis2mdl")


def test_mpu9250_without_its_magnetometer_is_explained():
    bus = FakeI2CBus(FakeClock())
    bus.attach(FakeMPU9250())
    with pytest.raises(DeviceError, match="AK8963 inside the MPU-9250 at 0x68 does not answer"):
        open_i2c_board(bus, clock=bus.clock)


@pytest.mark.parametrize(
    "chip, expected",
    [
        ("mpu9250", [(0x50, "eeprom?"), (0x68, "mpu9250")]),       # the AK8963 hides behind the bypass
        ("icm20948", [(0x50, "eeprom?"), (0x68, "icm20948")]),
        ("bno055", [(0x28, "bno055"), (0x50, "eeprom?")]),
        ("lsm6dsox+lis3mdl", [(0x1C, "lis3mdl"), (0x50, "eeprom?"), (0x6A, "lsm6dsox")]),
        ("lsm6ds33+lis2mdl", [(0x1E, "lis2mdl"), (0x50, "eeprom?"), (0x6A, "lsm6ds33")]),
    ],
)
def test_scan_finds_the_chips(chip, expected):
    rig = fake_board(chip)
    assert scan(rig.bus) == expected


def test_scan_restores_the_bypass_setting():
    rig = fake_board("mpu9250", eeprom=False)
    mpu = rig.chips["mpu9250"]
    assert not mpu.bypass_active
    assert scan(rig.bus, probe_bypass=True) == [(0x0C, "ak8963"), (0x68, "mpu9250")]
    assert not mpu.bypass_active and mpu.reg(0x37) == 0x00
    assert scan(rig.bus) == [(0x68, "mpu9250")]


def test_slow_reader_gets_the_latest_sample_and_the_gap_is_counted():
    rig = fake_board("mpu9250", constant_scene())
    with rig.open() as board:
        board.start_stream()
        _collect(board, 3)
        rig.clock.sleep(0.5)                        # the application was busy for half a second
        got = board.read_samples()
        assert len(got) == 1
        assert 45 <= board.dropped_samples <= 55     # about 50 IMU samples overwritten in the chip, plus mag overruns


def test_read_before_start_and_disconnect():
    rig = fake_board("lsm6dsox+lis3mdl")
    board = rig.open()
    with pytest.raises(DeviceError, match="start_stream"):
        board.read_samples()
    board.start_stream()
    _collect(board, 2)
    rig.bus.detach(0x6A)
    with pytest.raises(DeviceDisconnected, match="stopped answering"):
        board.read_samples()
    board.close()
    board.close()


def test_background_polling_thread_with_the_real_clock():
    bus = FakeI2CBus(SystemClock())
    mpu = bus.attach(FakeMPU9250(constant_scene(mag=(20.0, -5.0, 40.0))))
    bus.attach(FakeAK8963(mpu, constant_scene(mag=(20.0, -5.0, 40.0))))
    board = open_i2c_board(bus, eeprom=False)        # no injected clock: a polling thread
    board.clock.sleep = lambda dt: None              # skip the chips' real reset pauses from here on
    try:
        board.start_stream()
        samples = []
        deadline = time.monotonic() + 5.0
        while len([s for s in samples if s.mag]) < 3 and time.monotonic() < deadline:
            samples += board.read_samples(timeout=0.5)
        mags = [s.mag for s in samples if s.mag]
        assert len(mags) >= 3
        assert _within(mags[0], (-5.0, -20.0, 40.0), 0.15 * 1.25)   # chip (20,-5,40) -> MPU (-5,20,-40) -> body
        assert _within(samples[0].accel, (0.0, 0.0, G), G / 8192)
    finally:
        board.close()
    assert board._thread is None


# --- calibration in offset registers ---

HARD = CalibrationRecord(method=1, hard_iron_uT=(12.5, -7.25, 30.0), field_uT=48.0, quality_deg=1.5, timestamp=7)
FULL = CalibrationRecord(method=4, hard_iron_uT=(12.5, -7.25, 30.0), soft_iron=(1.02, 0.01, 0, 0.01, 0.98, 0, 0, 0, 1),
                         field_uT=48.0)  # fmt: skip


def test_lis2mdl_offsets_hold_the_hard_iron_and_samples_stay_raw():
    field = (25.0, -10.0, 40.0)
    rig = fake_board("lsm6dsox+lis2mdl", constant_scene(mag=field), eeprom=False)
    with rig.open() as board:
        assert board.get_calibration() == CalibrationRecord.identity()
        assert board.get_calibration("stored") is None and not board.info.can_store
        with pytest.raises(BoardRejected, match="only a hard-iron offset") as err:
            board.set_calibration(FULL)
        assert err.value.code == ErrorCode.OUT_OF_RANGE
        board.set_calibration(HARD)
        assert board.get_calibration("staged") == HARD
        board.commit()
        active = board.get_calibration()
        assert _within(active.hard_iron_uT, HARD.hard_iron_uT, 0.15) and active.timestamp == 7
        chip = rig.chips["lis2mdl"]
        chip_offset = [round(v / 0.15) for v in (12.5, -7.25, -30.0)]  # body -> LIS2MDL chip: x=x, y=y, z=-z
        assert list(chip.offsets()) == chip_offset
        board.start_stream()
        mags = [s.mag for s in _collect(board, 10) if s.mag]
        assert _within(mags[-1], field, 0.15)                           # raw measurement, not corrected
        raw = chip.regs[0][0x68:0x6A]
        assert int.from_bytes(bytes(raw), "little", signed=True) == round(25.0 / 0.15) - chip_offset[0]


def test_bno055_offsets_and_radius_written_in_config_mode_and_read_back():
    rig = fake_board("bno055", eeprom=False)
    with rig.open() as board:
        board.set_calibration(HARD)
        board.commit()
        chip = rig.chips["bno055"]
        assert chip.mag_offset == (200, 116, -480) and chip.mag_radius == 768   # 1/16 µT per LSB, chip axes
        assert chip.ignored_writes == 0                                          # written in CONFIG mode
        board.start_stream()
        assert chip.mode == 0x07 and chip.mag_offset == (200, 116, -480)
        active = board.get_calibration()
        assert active.hard_iron_uT == (12.5, -7.25, 30.0) and active.field_uT == 48.0
        with pytest.raises(BoardRejected, match="MAG_RADIUS holds at most 60"):
            board.set_calibration(CalibrationRecord(method=1, field_uT=65.0))
        board.factory_reset()
        assert chip.mag_offset == (0, 0, 0) and board.get_calibration() == CalibrationRecord.identity()
    reopened = rig.open()
    assert reopened.get_calibration() == CalibrationRecord.identity()


def test_board_without_storage_explains_itself():
    rig = fake_board("mpu9250", eeprom=False)
    with rig.open() as board:
        for call in (board.get_calibration, lambda: board.set_calibration(HARD), board.commit, board.revert):
            with pytest.raises(DeviceError, match="cannot store a calibration"):
                call()


def test_bad_record_is_refused_and_commit_needs_a_staged_record():
    rig = fake_board("mpu9250")
    with rig.open() as board:
        with pytest.raises(BoardRejected) as err:
            board.commit()
        assert err.value.code == ErrorCode.NOTHING_STAGED
        with pytest.raises(BoardRejected) as err:
            board.set_calibration(CalibrationRecord(soft_iron=(9, 0, 0, 0, 1, 0, 0, 0, 1)))
        assert err.value.code == ErrorCode.OUT_OF_RANGE
