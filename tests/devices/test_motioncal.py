"""MotionCal-compatible boards: the packet, the line format, and a session with the pty fake."""

import struct
import time

import numpy as np
import pytest

from devices.drivers.motioncal import (
    LineSplitter,
    MotionCalBoard,
    crc16_modbus,
    decode_packet,
    encode_packet,
    parse_line,
)
from devices.drivers.profiles import motioncal_profile
from devices.errors import AddressError, DeviceError
from devices.simulated.board import RecordingSource
from devices.simulated.simulate import simulate
from devices.transports.serial import SerialTransport
from firmware_protocol.record import CalibrationRecord
from magcal.recording import read_recording
from tests.doubles.motioncal_board import FakeMotionCalBoard


def test_crc16_modbus_check_value():
    assert crc16_modbus(b"123456789") == 0x4B37


def test_packet_layout():
    soft = [[1.1, 0.01, 0.02], [0.01, 0.9, 0.03], [0.02, 0.03, 1.05]]
    packet = encode_packet((1, 2, 3), (4, 5, 6), (7, 8, 9), 48.5, soft)
    assert len(packet) == 68 and packet[:2] == bytes((117, 84))
    floats = struct.unpack("<16f", packet[2:66])
    expected = (1, 2, 3, 4, 5, 6, 7, 8, 9, 48.5, 1.1, 0.9, 1.05, 0.01, 0.02, 0.03)
    assert np.allclose(floats, expected, rtol=1e-6)
    crc = crc16_modbus(packet[:66])
    assert packet[66] == crc & 0xFF and packet[67] == crc >> 8  # low byte first
    assert crc16_modbus(packet) == 0  # what the sketches check
    assert np.allclose(decode_packet(packet)["soft_iron"], soft, rtol=1e-6)
    corrupt = bytearray(packet)
    corrupt[10] ^= 1
    with pytest.raises(ValueError):
        decode_packet(bytes(corrupt))


def test_lines():
    splitter = LineSplitter()
    lines = splitter.feed(b"Raw:1,-2,3,4,5,6,7,8,9\r\nCal1:0.100,0,0,0,0,0,1.5,2,3,50.000\r\nCal2:1,0,0,0,1,0,0,0")
    assert lines == [b"Raw:1,-2,3,4,5,6,7,8,9", b"Cal1:0.100,0,0,0,0,0,1.5,2,3,50.000"]
    assert splitter.feed(b",1\r") == [b"Cal2:1,0,0,0,1,0,0,0,1"]
    assert parse_line(lines[0]) == ("raw", (1, -2, 3, 4, 5, 6, 7, 8, 9))
    assert parse_line(lines[1])[1][9] == 50.0
    assert parse_line(b"Uni:1.0,2.0")[0] == "text"
    for broken in (b"Raw:1,2,3", b"Raw:1,2,x,4,5,6,7,8,9", b"Cal1:nan,0,0,0,0,0,0,0,0,0"):
        with pytest.raises(ValueError):
            parse_line(broken)


def test_profiles():
    assert motioncal_profile().name == "adafruit"
    assert np.array_equal(motioncal_profile("nxp", "y,x,-z").matrix, [[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    with pytest.raises(AddressError):
        motioncal_profile("teensy")
    with pytest.raises(AddressError):
        motioncal_profile("adafruit", "x,x,z")


@pytest.fixture
def motioncal(broad_file):
    """A fake Adafruit-style sketch on a pty streaming the first seconds of a BROAD excerpt, and its driver."""
    rec = read_recording(broad_file("broad_04_slow_rotation_breaks.csv")).select(slice(0, 900))
    columns = {"t": rec.t, **{f"a{c}": rec.accel[:, i] for i, c in enumerate("xyz")},
               **{f"g{c}": rec.gyro[:, i] for i, c in enumerate("xyz")},
               **{f"m{c}": rec.mag[:, i] for i, c in enumerate("xyz")}}
    fake = FakeMotionCalBoard(RecordingSource(columns), rate_hz=400.0, echo_on_receipt=True).start()
    board = MotionCalBoard(SerialTransport.open(fake.port))
    yield fake, board, rec
    board.close()
    fake.stop()


def test_raw_lines_become_frd_samples_within_one_count(motioncal):
    fake, board, rec = motioncal
    samples = []
    while len(samples) < 100:
        samples += board.read_samples(timeout=2.0)
    got = np.array([[*s.accel, *s.gyro, *s.mag] for s in samples])
    rows = np.column_stack([rec.accel, rec.gyro, rec.mag])
    one_count = np.repeat([9.8 / 8192, np.radians(1 / 16), 0.1], 3) + 1e-9
    for sample in got:  # every printed sample is one of the recording's rows, to one count in all nine values
        assert np.any(np.all(np.abs(rows - sample) <= one_count, axis=1))
    assert np.all(np.diff([s.t for s in samples]) > 0)
    assert board.info.kind == "motioncal" and "no_staging" in board.info.capabilities


def test_set_calibration_keeps_offsets_maps_axes_and_confirms(motioncal):
    fake, board, _ = motioncal
    record = CalibrationRecord(method=4, hard_iron_uT=(4.7, -3.3, 7.6), field_uT=48.0,
                               soft_iron=(1.02, 0.01, 0.005, 0.01, 0.985, -0.004, 0.005, -0.004, 1.01))
    offsets_before = (fake.cal["accel"], fake.cal["gyro"])
    board.set_calibration(record)
    board.commit()
    assert fake.packets_received == 1
    assert np.allclose(fake.cal["accel"], offsets_before[0], atol=1e-6)  # kept, not zeroed
    assert np.allclose(fake.cal["gyro"], offsets_before[1], atol=1e-6)
    # chip axes are x forward, y left, z up: body (x, -y, -z)
    assert np.allclose(fake.cal["hard_iron"], (4.7, 3.3, -7.6), atol=1e-5)
    p = np.diag([1, -1, -1])
    assert np.allclose(fake.cal["soft_iron"], p @ np.reshape(record.soft_iron, (3, 3)) @ p, atol=1e-6)
    back = board.get_calibration()
    assert np.allclose(back.hard_iron_uT, record.hard_iron_uT, atol=5e-4)
    assert np.allclose(back.soft_iron, record.soft_iron, atol=5e-5)
    board.revert()
    assert np.allclose(fake.cal["hard_iron"], 0.0) and fake.packets_received == 2


def test_what_a_sketch_cannot_store_is_refused(motioncal):
    _, board, _ = motioncal
    with pytest.raises(DeviceError, match="symmetric soft-iron"):
        board.set_calibration(CalibrationRecord(soft_iron=(1, 0.1, 0, 0, 1, 0, 0, 0, 1)))
    with pytest.raises(DeviceError, match="heading-deviation"):
        board.set_calibration(CalibrationRecord(deviation_deg=(1.0, 0, 0, 0, 0)))
    assert board.get_calibration("staged") is None


# --- timing: a board read late, or opened after it had printed for a while -----------------------------------------


def sim_columns(still_s=2.0, turn_s=40.0):
    sim = simulate("A", seed=5, still_s=still_s, turn_s=turn_s)
    return {k: sim.columns[k] for k in ("t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz")}


def loop_times(board, fake, samples):
    """The sketch's own loop time of each sample, found by its Raw: counts (the simulated noise makes them unique)."""
    printed = {counts: t for t, counts in fake.sent}
    p, scales = board.profile.matrix, board.profile.scales
    out = []
    for s in samples:
        chip = np.concatenate([p.T @ np.asarray(v) for v in (s.accel, s.gyro, s.mag)])
        out.append(printed[tuple(int(round(x)) for x in chip / scales)])
    return np.array(out)


def read_for(board, seconds):
    samples, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        samples += board.read_samples(timeout=0.2)
    return samples


def test_thirty_seconds_buffered_before_the_port_opens_are_discarded_and_the_rest_keeps_the_loop_times():
    """Lines the sketch printed while nobody read (Adafruit_AHRS calibration.ino prints a Raw: and a Uni: line every
    loop) come as one burst when the port opens; stamped at arrival, 1,902 rows fell within 0.4 s."""
    with FakeMotionCalBoard(RecordingSource(sim_columns()), rate_hz=100.0, backlog_s=30.0) as fake:
        board = MotionCalBoard(SerialTransport.open(fake.port))
        samples = read_for(board, 2.0)
        board.close()
    # The 3,000 lines printed before the open are dropped: the discard counter sees all but the ones the
    # identification reads (80-110 on this machine, so a fixed 2,900 failed under load); that none of them
    # becomes a sample is the truth.min() check below.
    assert sum(1 for t, _ in fake.sent if t < fake.backlog_s) == 3000
    assert board.discarded_lines >= 2800 and board.dropped_samples == 0
    truth = loop_times(board, fake, samples)
    stamps = np.array([s.t for s in samples])
    assert truth.min() >= 29.9 and len(samples) >= 150  # only what the board printed after the port opened
    offset = stamps - truth
    assert offset.max() - offset.min() < 0.03  # stamps follow the sketch's loop, not the bursts of arrival
    assert np.all(np.diff(stamps) > 0)


@pytest.mark.slow
def test_lines_lost_while_the_reader_was_away_are_one_gap_and_the_stamps_stay_on_the_loop():
    with FakeMotionCalBoard(RecordingSource(sim_columns()), rate_hz=100.0) as fake:
        board = MotionCalBoard(SerialTransport.open(fake.port))
        samples = read_for(board, 1.5)
        time.sleep(2.5)  # the pty holds about 1.5 s of lines; the sketch's next lines are dropped
        samples += read_for(board, 1.5)
        board.stop_stream()
        samples += board.read_samples(timeout=0.1)
        board.close()
    assert fake.lines_dropped > 100
    truth = loop_times(board, fake, samples)
    missing = int(round((truth[-1] - truth[0]) * 100)) + 1 - len(samples)
    assert missing > 50 and abs(board.dropped_samples - missing) <= 3
    assert len(board.gaps) == 1
    offset = np.array([s.t for s in samples]) - truth
    assert offset.max() - offset.min() < 0.05
