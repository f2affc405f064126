"""The C board emulator driven over a real pseudo-terminal with pyserial and the Python codec.

Covers the end-to-end path a real board takes: IDENTIFY, SAMPLE streaming from a recording (values,
NO_NEW_MAG, counters, timestamps, looping), staging/commit/revert/factory reset with the flash in a file
across restarts, torn commits (power cut at several flash steps) and fault injection.
"""

import math
import os
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from firmware_protocol import messages as m
from firmware_protocol.errors import ErrorCode
from firmware_protocol.framing import FrameDecoder, encode_frame
from firmware_protocol.record import CalibrationRecord
from firmware_protocol.storage import read_slots

serial = pytest.importorskip("serial")

ROOT = Path(__file__).resolve().parents[2]
C_DIR = ROOT / "firmware_protocol" / "c"
CC = shutil.which("cc") or shutil.which("gcc")
MAKE = shutil.which("make")

pytestmark = [
    pytest.mark.skipif(CC is None or MAKE is None,
                       reason="no C compiler (cc or gcc) or no make: cannot build the emulator"),
    pytest.mark.skipif(sys.platform == "win32", reason="the emulator needs POSIX pseudo-terminals"),
]

# What the emulator announces in IDENTITY (float32 values, as on the wire).
ACCEL_SCALE = 9.80665 / 8192
GYRO_SCALE = 2000 / 32768 * math.pi / 180
MAG_SCALE = 0.15

ROWS = 60
DT = 0.02  # 50 Hz
SECTOR = 256
COMMIT_STEPS = 1 + 100 // 4  # one sector erase, then 25 word writes (generation last)


def f32(x):
    import struct

    return struct.unpack("<f", struct.pack("<f", x))[0]


def expected_counts(i):
    """Integer counts row i is built from (the CSV holds count * scale plus a sub-count offset)."""
    accel = (100 * i - 3000, -8192 + 7 * i, 4096 - 50 * i)
    gyro = (-20 * i, 11 * i + 5, 1000 - i)
    mag = (130 + 3 * i, -200 + 2 * i, 290 - 4 * i)
    return accel, gyro, mag


def has_mag(i):
    return i % 3 == 0  # magnetometer at a third of the IMU rate


@pytest.fixture(scope="module")
def emulator(tmp_path_factory):
    build = tmp_path_factory.mktemp("emu-build")
    result = subprocess.run(
        [MAKE, "--no-print-directory", "-C", str(C_DIR), f"BUILD={build}", f"CC={CC}", "emulator"],
        capture_output=True, text=True, timeout=240,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return build / "board_emulator"


def write_recording(path, dt):
    """A recording with shuffled columns, an extra column, comments and rows without mag."""
    lines = ["# source: test_board_emulator", "# rate_hz: 50", "t,mx,my,mz,ax,ay,az,heading_true,gx,gy,gz"]
    for i in range(ROWS):
        accel, gyro, mag = expected_counts(i)
        # Offsets well inside +-0.5 count, so the expected integer is unambiguous.
        a = [(c + 0.3) * f32(ACCEL_SCALE) for c in accel]
        g = [(c - 0.2) * f32(GYRO_SCALE) for c in gyro]
        mg = [f"{(c + 0.1) * f32(MAG_SCALE):.6f}" for c in mag] if has_mag(i) else ["", "", ""]
        lines.append(",".join([f"{i * dt:.4f}", *mg, *(f"{v:.9f}" for v in a), f"{i * 6.0:.1f}",
                               *(f"{v:.9f}" for v in g)]))
        if i == 10:
            lines.append("# a comment between rows")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return write_recording(tmp_path_factory.mktemp("rec") / "turn.csv", DT)


@pytest.fixture(scope="module")
def fast_recording(tmp_path_factory):
    """The same rows at 1 kHz, for real-time streaming tests that must not take long."""
    return write_recording(tmp_path_factory.mktemp("rec") / "turn_1khz.csv", 0.001)


class Board:
    """One emulator process on a pty, spoken to with the Python codec."""

    def __init__(self, exe, *args):
        self.proc = subprocess.Popen([str(exe), "--pty", *map(str, args)], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE)
        ready, _, _ = select.select([self.proc.stdout], [], [], 10)
        assert ready, "emulator printed no pty path"
        self.path = self.proc.stdout.readline().decode().strip()
        assert self.path.startswith("/dev/"), self.path
        self.port = serial.Serial(self.path, 115200, timeout=0)
        self.decoder = FrameDecoder()
        self.seq = 0
        self.samples = []
        self.pending = []

    def _pump(self, deadline):
        wait = max(0.0, deadline - time.monotonic())
        select.select([self.port.fileno()], [], [], min(wait, 0.05))
        data = self.port.read(65536)
        for frame in self.decoder.feed(data):
            msg = m.decode_message(frame)
            (self.samples if isinstance(msg, m.Sample) else self.pending).append((frame, msg))

    def send_raw(self, wire):
        self.port.write(wire)
        self.seq = (self.seq + 1) & 0xFF

    def request(self, msg, timeout=3.0):
        """Send one request; return its reply (SAMPLE frames meanwhile are collected)."""
        seq = self.seq
        self.send_raw(m.encode_message(msg, seq))
        return self.reply_to(seq, timeout)

    def reply_to(self, seq, timeout=3.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self._pump(deadline)
            for index, (frame, msg) in enumerate(self.pending):
                del self.pending[index]
                assert getattr(msg, "request_seq", seq) == seq, msg
                return msg
        raise AssertionError(f"no reply to request seq {seq} within {timeout} s")

    def collect_samples(self, count, timeout=5.0):
        deadline = time.monotonic() + timeout
        while len(self.samples) < count and time.monotonic() < deadline:
            self._pump(deadline)
        return [msg for _, msg in self.samples]

    def close(self):
        """Close the pty like a host that goes away; the emulator must exit 0 on its own."""
        self.port.close()
        try:
            code = self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        self.proc.stdout.close()
        self.proc.stderr.close()
        return code


@pytest.fixture
def boards():
    started = []
    yield started
    for board in started:
        if board.proc.poll() is None:
            board.proc.kill()
            board.proc.wait()


def start(boards, exe, *args):
    board = Board(exe, *args)
    boards.append(board)
    return board


def check_sample(sample, counter, dt=DT):
    """Sample number `counter` equals recording row counter % ROWS (mag repeated from the last row
    that had one); the device clock runs on the recording's time, looping after ROWS * dt."""
    row = counter % ROWS
    accel, gyro, mag = expected_counts(row)
    assert sample.sample_counter == counter & 0xFFFF
    assert sample.timestamp_us == round(counter * dt * 1e6)
    assert sample.accel == accel and sample.gyro == gyro
    assert sample.no_new_mag == (not has_mag(row))
    last_mag_row = row - row % 3
    assert sample.mag == expected_counts(last_mag_row)[2]
    # And in SI units the host gets the recording back to within half a count.
    assert abs(sample.accel[0] * f32(ACCEL_SCALE) - (accel[0] + 0.3) * f32(ACCEL_SCALE)) <= 0.5 * ACCEL_SCALE


def record_a():
    return CalibrationRecord(method=4, hard_iron_uT=(12.5, -3.0, 40.25),
                             soft_iron=(1.02, 0.01, 0, 0.01, 0.98, 0, 0, 0, 1.0),
                             deviation_deg=(0.5, 1.0, -0.25, 0, 0), field_uT=48.2, dip_deg=64.5, quality_deg=0.7,
                             timestamp=1_700_000_000)


def record_b():
    return CalibrationRecord(method=5, hard_iron_uT=(-7.0, 22.0, 3.5), field_uT=51.0, dip_deg=-30.0, quality_deg=1.5,
                             timestamp=1_700_000_999)


def stored_in_flash(flash):
    image = flash.read_bytes()
    assert len(image) == 2 * SECTOR
    return read_slots(image[0:100], image[SECTOR:SECTOR + 100])


def test_identify_and_stream(emulator, recording, boards):
    board = start(boards, emulator, "--fast", "--recording", recording, "--name", "bench-7",
                  "--uid", "0011223344556677")
    identity = board.request(m.Identify(1, 1))
    assert isinstance(identity, m.Identity)
    assert identity.protocol_version == 1 and identity.name == "bench-7"
    assert identity.unique_id == bytes.fromhex("0011223344556677")
    assert identity.capabilities == m.Capability.CAN_STREAM | m.Capability.CAN_STORE | m.Capability.FACTORY_RESET
    assert identity.sensors == m.Sensor.ACCEL | m.Sensor.GYRO | m.Sensor.MAG
    assert (identity.accel_rate_hz, identity.gyro_rate_hz, identity.mag_rate_hz) == (50, 50, 17)
    assert identity.accel_scale == f32(ACCEL_SCALE) and identity.gyro_scale == f32(GYRO_SCALE)
    assert identity.mag_scale == f32(MAG_SCALE)

    ack = board.request(m.StreamStart(0))
    assert isinstance(ack, m.Ack) and ack.request_type == m.StreamStart.TYPE
    samples = board.collect_samples(2 * ROWS + 15)  # more than one pass: the recording loops
    assert len(samples) >= 2 * ROWS + 15
    for counter, sample in enumerate(samples[: 2 * ROWS + 15]):
        check_sample(sample, counter)
    assert isinstance(board.request(m.StreamStop()), m.Ack)
    assert board.decoder.crc_errors == board.decoder.framing_errors == board.decoder.oversize == 0
    assert board.decoder.seq_gaps == 0  # replies and samples share the board's sequence counter
    assert board.close() == 0


def test_calibration_round_trip_survives_restart(emulator, recording, boards, tmp_path):
    flash = tmp_path / "flash.bin"
    board = start(boards, emulator, "--fast", "--flash", flash)
    identity_record = CalibrationRecord.identity().pack()

    active = board.request(m.GetCal(m.CalWhich.ACTIVE))
    assert isinstance(active, m.Cal) and active.record.pack() == identity_record
    nak = board.request(m.GetCal(m.CalWhich.STAGED))
    assert isinstance(nak, m.Nak) and nak.error_code == ErrorCode.NOTHING_STAGED
    nak = board.request(m.Commit())
    assert isinstance(nak, m.Nak) and nak.error_code == ErrorCode.NOTHING_STAGED

    # Refusals: record CRC broken, a range violated, wrong length.
    broken = bytearray(record_a().pack())
    broken[10] ^= 0x40
    board.send_raw(encode_frame(m.SetCal.TYPE, board.seq, bytes(broken)))
    nak = board.reply_to((board.seq - 1) & 0xFF)
    assert isinstance(nak, m.Nak) and nak.error_code == ErrorCode.BAD_CRC
    nak = board.request(m.SetCal(CalibrationRecord(soft_iron=(6.0, 0, 0, 0, 1, 0, 0, 0, 1))))
    assert isinstance(nak, m.Nak) and nak.error_code == ErrorCode.OUT_OF_RANGE
    board.send_raw(encode_frame(m.SetCal.TYPE, board.seq, record_a().pack()[:91]))
    nak = board.reply_to((board.seq - 1) & 0xFF)
    assert isinstance(nak, m.Nak) and nak.error_code == ErrorCode.BAD_LENGTH

    assert isinstance(board.request(m.SetCal(record_a())), m.Ack)
    staged = board.request(m.GetCal(m.CalWhich.STAGED))
    assert staged.which == m.CalWhich.STAGED and staged.record.pack() == record_a().pack()
    assert board.request(m.GetCal(m.CalWhich.ACTIVE)).record.pack() == identity_record  # staging is not active
    assert isinstance(board.request(m.Commit()), m.Ack)
    assert board.request(m.GetCal(m.CalWhich.ACTIVE)).record.pack() == record_a().pack()
    assert board.request(m.GetCal(m.CalWhich.STORED)).record.pack() == record_a().pack()
    assert board.close() == 0

    # The Python storage logic reads the C board's flash the same way.
    record, slot, generation = stored_in_flash(flash)
    assert record.pack() == record_a().pack() and (slot, generation) == (0, 1)

    board = start(boards, emulator, "--fast", "--flash", flash)
    assert board.request(m.GetCal(m.CalWhich.ACTIVE)).record.pack() == record_a().pack()
    assert board.request(m.GetCal(m.CalWhich.STORED)).record.pack() == record_a().pack()
    # Revert drops staging and goes back to what is stored.
    assert isinstance(board.request(m.SetCal(record_b())), m.Ack)
    assert isinstance(board.request(m.Revert()), m.Ack)
    assert isinstance(board.request(m.GetCal(m.CalWhich.STAGED)), m.Nak)
    assert board.request(m.GetCal(m.CalWhich.ACTIVE)).record.pack() == record_a().pack()
    # Factory reset erases both slots.
    assert isinstance(board.request(m.FactoryReset()), m.Ack)
    assert board.request(m.GetCal(m.CalWhich.ACTIVE)).record.pack() == identity_record
    nak = board.request(m.GetCal(m.CalWhich.STORED))
    assert isinstance(nak, m.Nak) and nak.error_code == ErrorCode.NOTHING_STAGED
    assert board.close() == 0
    assert stored_in_flash(flash) == (None, None, 0)
    assert flash.read_bytes() == b"\xff" * (2 * SECTOR)


@pytest.mark.parametrize("step", [1, 2, 13, COMMIT_STEPS - 1, COMMIT_STEPS, COMMIT_STEPS + 1])
def test_torn_commit_leaves_old_or_new(emulator, boards, tmp_path, step):
    """Power cut during the N-th flash step of a commit: after restart the old record is in force
    (the generation word is written last), and a commit that got past its last step holds the new one."""
    flash = tmp_path / "flash.bin"
    board = start(boards, emulator, "--flash", flash)
    assert isinstance(board.request(m.SetCal(record_a())), m.Ack)
    assert isinstance(board.request(m.Commit()), m.Ack)
    assert board.close() == 0

    board = start(boards, emulator, "--flash", flash, "--die-in-commit", step)
    assert isinstance(board.request(m.SetCal(record_b())), m.Ack)
    if step <= COMMIT_STEPS:
        board.send_raw(m.encode_message(m.Commit(), board.seq))
        assert board.proc.wait(timeout=5) == 99
        board.port.close()
        expected = record_a()
    else:
        assert isinstance(board.request(m.Commit()), m.Ack)
        assert board.close() == 0
        expected = record_b()

    record, slot, _ = stored_in_flash(flash)
    assert record.pack() == expected.pack()
    board = start(boards, emulator, "--flash", flash)
    assert board.request(m.GetCal(m.CalWhich.ACTIVE)).record.pack() == expected.pack()
    # The board recovers: the next commit goes through and wins.
    assert isinstance(board.request(m.SetCal(record_b())), m.Ack)
    assert isinstance(board.request(m.Commit()), m.Ack)
    assert board.request(m.GetCal(m.CalWhich.STORED)).record.pack() == record_b().pack()
    assert board.close() == 0


def test_fault_injection_corrupts_but_survivors_are_exact(emulator, fast_recording, boards):
    board = start(boards, emulator, "--realtime", "--recording", fast_recording, "--corrupt-frames", "0.2",
                  "--drop-bytes", "0.002", "--seed", "7")
    for _ in range(20):  # requests may be lost too: retry like a host does
        board.send_raw(m.encode_message(m.StreamStart(0), board.seq))
        try:
            if isinstance(board.reply_to((board.seq - 1) & 0xFF, timeout=0.5), m.Ack):
                break
        except AssertionError:
            continue
    samples = board.collect_samples(400)
    assert len(samples) >= 400
    decoder = board.decoder
    assert decoder.crc_errors + decoder.framing_errors > 20
    assert decoder.seq_gaps > 20
    # Every frame that passed the CRC is exactly the recording row its counter names (no wrap
    # in well under a minute at 1 kHz, so the counter is the sample's true index).
    counters = [sample.sample_counter for sample in samples]
    assert counters == sorted(counters) and len(set(counters)) == len(counters)
    assert counters[-1] - counters[0] + 1 > len(samples)  # some were lost on the way
    for sample in samples:
        check_sample(sample, sample.sample_counter, dt=0.001)
    board.proc.send_signal(signal.SIGTERM)
    assert board.proc.wait(timeout=5) == 0
    board.port.close()


def test_stdio_mode_and_bad_recording(emulator, tmp_path):
    wire = m.encode_message(m.Identify(), 0) + m.encode_message(m.GetCal(m.CalWhich.STAGED), 1)
    result = subprocess.run([str(emulator), "--stdio"], input=wire, capture_output=True, timeout=10)
    assert result.returncode == 0
    decoder = FrameDecoder()
    replies = [m.decode_message(f) for f in decoder.feed(result.stdout)]
    assert isinstance(replies[0], m.Identity) and replies[0].name == "magcal-emulator"
    assert isinstance(replies[1], m.Nak) and replies[1].request_seq == 1

    bad = tmp_path / "bad.csv"
    bad.write_text("t,ax,ay,az,gx,gy,gz,mx,my\n0,0,0,0,0,0,0,1,2\n")
    result = subprocess.run([str(emulator), "--stdio", "--recording", str(bad)],
                            capture_output=True, text=True, timeout=10)
    assert result.returncode == 2
    assert "line 1: the header lacks the column 'mz'" in result.stderr
    bad.write_text("t,ax,ay,az,gx,gy,gz,mx,my,mz\n0,0,0,0,0,0,0,1,,\n")
    result = subprocess.run([str(emulator), "--stdio", "--recording", str(bad)],
                            capture_output=True, text=True, timeout=10)
    assert result.returncode == 2 and "line 2: mx, my, mz must be empty together" in result.stderr


def cpu_seconds(pid):
    """utime + stime of a process from /proc (Linux), in seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to read a process's CPU time")
def test_waiting_for_a_host_costs_no_cpu(emulator):
    """Until a host opens the pty, the master reports POLLHUP at once; the emulator must sleep, not spin."""
    proc = subprocess.Popen([str(emulator), "--pty"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        select.select([proc.stdout], [], [], 10)
        assert proc.stdout.readline().decode().startswith("/dev/")
        start_cpu, start = cpu_seconds(proc.pid), time.monotonic()
        time.sleep(1.0)
        used = (cpu_seconds(proc.pid) - start_cpu) / (time.monotonic() - start)
        assert used < 0.05, f"the emulator used {used:.0%} of a CPU while no host had the port open"
    finally:
        proc.terminate()
        proc.wait(timeout=5)
        proc.stdout.close()
        proc.stderr.close()


@pytest.mark.parametrize("step", [1, 2])
def test_power_cut_during_factory_reset_never_brings_back_an_older_record(emulator, boards, tmp_path, step):
    """--die-in-reset N cuts power in the N-th flash step of the next factory reset (SPEC.md §11 "Factory
    reset"). Three commits leave the newest record in slot 0 and an older one in slot 1."""
    flash = tmp_path / "flash.bin"
    board = start(boards, emulator, "--flash", flash)
    for record in (record_a(), record_b(), record_a()):
        assert isinstance(board.request(m.SetCal(record)), m.Ack)
        assert isinstance(board.request(m.Commit()), m.Ack)
    assert board.close() == 0
    assert stored_in_flash(flash)[1:] == (0, 3)

    board = start(boards, emulator, "--flash", flash, "--die-in-reset", step)
    board.send_raw(m.encode_message(m.FactoryReset(), board.seq))
    assert board.proc.wait(timeout=5) == 99
    board.port.close()
    record, _slot, _gen = stored_in_flash(flash)
    assert record is None or record.pack() == record_a().pack(), f"step {step} brought back {record}"
    board = start(boards, emulator, "--flash", flash)
    active = board.request(m.GetCal(m.CalWhich.ACTIVE)).record
    assert active.pack() in (record_a().pack(), CalibrationRecord.identity().pack())
    assert board.close() == 0


def test_the_board_refuses_calibrations_no_board_can_have(emulator, boards):
    """SPEC.md §9 physical bounds, enforced by the C library's check behind SET_CAL: nothing reaches COMMIT."""
    board = start(boards, emulator)
    for bad in (CalibrationRecord(method=4, hard_iron_uT=(900.0, -900.0, 900.0), field_uT=48.0),
                CalibrationRecord(method=4, hard_iron_uT=(1e30, 0.0, 0.0), field_uT=48.0),
                CalibrationRecord(method=4, soft_iron=(5.0, 0, 0, 0, 0.25, 0, 0, 0, 0.25), field_uT=48.0),
                CalibrationRecord(method=4, field_uT=300.0)):
        nak = board.request(m.SetCal(bad))
        assert isinstance(nak, m.Nak) and nak.error_code == ErrorCode.OUT_OF_RANGE, bad
    nak = board.request(m.Commit())
    assert isinstance(nak, m.Nak) and nak.error_code == ErrorCode.NOTHING_STAGED
    assert board.close() == 0
