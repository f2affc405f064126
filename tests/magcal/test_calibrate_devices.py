"""`magcal calibrate` over real pseudo-terminals: the C board emulator and a MotionCal-style sketch, each streaming
a simulated calibration turn (a person who did what the prompts asked, recorded)."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from tests.doubles.emulator import EmulatorProcess
from tests.doubles.motioncal_board import FakeMotionCalBoard
from tests.doubles.reset_on_open import ResetOnOpen
from devices.registry import open_board
from devices.simulated.board import RecordingSource
from devices.simulated.hand import Hand
from devices.simulated.simulate import simulate
from magcal.angles import wrap_180
from magcal.earth_field import EarthField
from magcal.cli_calibrate import COMMAND
from magcal.fit.common import heading_tilt
from magcal.recording import Recording, read_recording, write_recording
from magcal.session import GuidedSession, Progress, SessionOptions, SessionSettings
from magcal.writeback import read_calibration

REQUIRED = ("t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz")


def turn_recording(still_s=4.0, turn_s=20.0, **options):
    sim = simulate("A", seed=3, still_s=still_s, turn_s=turn_s, **options)
    return sim, {k: sim.columns[k] for k in REQUIRED}


def heading_error(cal, sim):
    """RMS error against the truth of the recorded turn, and the oracle's (true calibration, true attitude)."""
    c = sim.columns
    rows = ~np.isnan(c["mx"])
    mag = np.column_stack([c[k][rows] for k in ("mx", "my", "mz")])
    roll, pitch, truth = np.radians(c["roll_true"][rows]), np.radians(c["pitch_true"][rows]), c["heading_true"][rows]
    heading = cal.heading(mag, roll, pitch) if cal.heading_mode == "tilt" else cal.heading(mag)
    rms = lambda h: float(np.sqrt(np.mean(wrap_180(h - truth) ** 2)))  # noqa: E731
    return rms(heading), rms(heading_tilt(sim.true_calibration.apply(mag), roll, pitch))


@pytest.mark.slow
def test_calibrate_the_c_emulator_over_a_pty_and_the_flash_keeps_it(emulator, tmp_path):
    sim, columns = turn_recording()
    csv = tmp_path / "turn.csv"
    write_recording(csv, Recording.from_columns(columns))
    flash = tmp_path / "flash.bin"
    # a board that resets when the port opens (DTR): its bootloader eats the first requests, then a banner
    with EmulatorProcess(emulator, recording=csv, flash=flash, fast=True) as emu, \
            ResetOnOpen(emu.port, boot_s=1.5) as port:
        result = CliRunner().invoke(COMMAND, [f"serial://{port.port}?protocol=magcal", "--yes", "--json", "--out",
                                              str(tmp_path / "out"), "--verify-time", "2"])
        assert port.resets == 1 and port.bytes_eaten > 0
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["written"] and out["write"]["committed"] and out["board"]["kind"] == "magcal-protocol"
    with EmulatorProcess(emulator, recording=csv, flash=flash, fast=True) as emu:  # power cycle
        board = open_board(emu.port)
        held = read_calibration(board, "stored")
        board.close()
    assert held.method == out["method"]
    assert np.allclose(held.hard_iron, out["calibration"]["hard_iron_uT"], rtol=1e-6, atol=1e-5)
    error, oracle = heading_error(held, sim)
    assert error <= 1.3 * oracle + 0.5


def test_killing_the_emulator_mid_turn_is_exit_3_with_the_recording_kept(emulator, tmp_path):
    _, columns = turn_recording()
    csv = tmp_path / "turn.csv"
    write_recording(csv, Recording.from_columns(columns))
    with EmulatorProcess(emulator, recording=csv, fast=True) as emu:
        board = open_board(emu.port)

        def pull_the_plug(event):
            turned_a_quarter = isinstance(event, Progress) and event.step == "turn" and event.yaw_deg > 90
            if turned_a_quarter and emu.process.poll() is None:
                emu.process.kill()

        result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True, plot=False),
                               listener=pull_the_plug).run()
        board.close()
    assert result.exit_code == 3 and "went away in the middle of the session" in result.message
    assert str(result.recording_path) in result.message
    rec = read_recording(result.recording_path)
    assert rec.t.size > 500 and 3 in set(rec.extra["step"].astype(int))


def pre_rolled_turn(pre_roll_s=30.0, still_s=2.5, turn_s=11.0, end_still_s=6.0):
    """A simulated recording that starts with `pre_roll_s` of turning nobody read, then a still, a turn, a still."""
    from devices.simulated.hand import Still, Turn
    from devices.simulated.simulate import BoardSimulator, SimulatedRecording

    board = BoardSimulator("A", seed=3, hand=Hand(rate_variation=0.1))
    board.script.extend([Turn(-540.0, duration_s=pre_roll_s), Still(still_s), Turn(360.0, duration_s=turn_s),
                         Still(end_still_s)])
    columns = board.read()
    sim = SimulatedRecording(columns, board.metadata(), board.sensors.true_calibration, board.script.segments)
    return sim, {k: columns[k] for k in REQUIRED}


def _check_motioncal_session(result, fake, sim, run_cli):
    assert result.write["committed"] and result.write["verified"] and fake.packets_received == 1
    cal = result.fit.calibration
    # the sketch holds the hard iron in its chip axes (x forward, y left, z up): body (x, -y, -z)
    assert np.allclose(fake.cal["hard_iron"], cal.hard_iron * (1, -1, -1), atol=2e-3)
    error, oracle = heading_error(cal, sim)
    assert error <= 1.3 * oracle + 0.5
    assert result.steps["turn"]["swept_deg"] < 400  # the gyro saw one turn, not the pre-roll squeezed in
    # files named after the board (a sketch has no uid: its kind), not after the port it was on
    assert result.recording_path.name.startswith("session-motioncal-") and "pts" not in result.write["backup"]
    for command in (("fit", result.recording_path), ("compare", result.recording_path)):
        out = run_cli(*command)
        assert out.exit_code == 0, out.output


@pytest.mark.slow
def test_calibrate_a_motioncal_sketch_opened_after_30_s_of_lines_and_re_read_the_recording(tmp_path, run_cli):
    """The sketch printed 30 s of a turn before the port was opened: those lines are dropped, the session's lines
    are stamped from the sketch's rate, and the session recording fits and compares offline."""
    # real time: a short recording (brisk but steady turn) and short still spells keep this test to ~15 s
    sim, columns = pre_rolled_turn()
    settings = SessionSettings(still_s=1.0, settle_s=0.5)
    with FakeMotionCalBoard(RecordingSource(columns), rate_hz=100.0, echo_on_receipt=True, backlog_s=30.0) as fake:
        board = open_board(fake.port)
        assert board.info.kind == "motioncal"
        warnings = []
        result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True, plot=False, verify_s=1.0,
                                                     settings=settings),
                               listener=lambda e: warnings.append(e.text) if e.__class__.__name__ == "Warning" else 0
                               ).run()
        board.close()
    assert result.exit_code == 0, result.message
    assert board.discarded_lines >= 2900 and not any("moving" in w for w in warnings), warnings
    _check_motioncal_session(result, fake, sim, run_cli)


@pytest.mark.slow
def test_calibrate_a_motioncal_sketch_on_an_avr_board_reset_by_the_open(tmp_path, run_cli):
    """An AVR board with the Adafruit sketch: reset by the open (boot window, banner), one byte per loop, a
    63-byte UART buffer, Cal1/Cal2 only every 100 loops: the paced packet arrives whole."""
    sim, columns = pre_rolled_turn(pre_roll_s=0.5)
    settings = SessionSettings(still_s=1.0, settle_s=0.5)
    fake = FakeMotionCalBoard(RecordingSource(columns), rate_hz=100.0, bytes_per_loop_limit=1, rx_buffer_size=63)
    try:
        with ResetOnOpen(fake.port, boot_s=1.0, on_boot=fake.start) as port:  # the sketch runs once booted
            board = open_board(port.port)
            assert board.info.kind == "motioncal"
            result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True, plot=False, verify_s=1.0,
                                                         settings=settings)).run()
            board.close()
    finally:
        fake.stop()
    assert result.exit_code == 0, result.message
    assert port.resets == 1 and fake.rx_overruns == 0
    _check_motioncal_session(result, fake, sim, run_cli)


@pytest.mark.slow
def test_calibrate_over_hid_reports(tmp_path):
    """The same session over 64-byte HID reports (fake hidapi device, Python protocol firmware behind it): a Teensy
    in Raw HID mode, whose serial-emulation interface hidapi lists first, read as cython-hidapi reads (a zero
    timeout blocks unless the device is non-blocking)."""
    from tests.doubles.hid_device import FakeHidModule, teensy_rawhid
    from devices.clock import VirtualClock
    from devices.simulated.board import ProtocolFirmware

    sim, columns = turn_recording()
    firmware = ProtocolFirmware(RecordingSource(columns), VirtualClock())
    board = open_board("hid://16c0:0486", hid_module=FakeHidModule(*teensy_rawhid(firmware)))
    try:  # the Earth's field given (place A's), so the recorded level turn needs no tilted circle after it
        result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True, plot=False, verify_s=1.0,
                                                     earth_field=EarthField(48.0, 62.0))).run()
        assert result.exit_code == 0, result.to_json()
        held = read_calibration(board, "stored")
    finally:
        board.close()
    error, oracle = heading_error(held, sim)
    assert error <= 1.3 * oracle + 0.5


@pytest.mark.slow
def test_calibrate_an_i2c_board_read_by_the_host(tmp_path):
    """An MPU-9250 + AK8963 on a register-level fake bus, fed the recorded turn, with a 24C02 keeping the record."""
    from tests.doubles.i2c_chips import fake_board, recording_scene

    sim, columns = turn_recording()
    rig = fake_board("mpu9250", recording_scene(columns))
    with rig.open() as board:
        result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True, plot=False, verify_s=1.0)).run()
        assert result.exit_code == 0, result.to_json()
        held = read_calibration(board, "stored")
    error, oracle = heading_error(held, sim)
    assert error <= 1.3 * oracle + 0.5


@pytest.mark.slow
def test_a_motioncal_board_lying_face_down_is_turned_level_by_gravity(tmp_path):
    """The sketch's chip lies face down (its z up is the board's down): the first still shows gravity along the
    driver's -z, the session turns the axes by x,-y,-z and calibrates; the packet is in the chip's own axes."""
    from devices.drivers.profiles import motioncal_profile

    sim, columns = turn_recording(still_s=5.0, turn_s=11.0, hand=Hand(rate_variation=0.1))
    settings = SessionSettings(still_s=1.0, settle_s=0.5)
    events = []
    with FakeMotionCalBoard(RecordingSource(columns), profile=motioncal_profile("adafruit", "x,y,z"),
                            rate_hz=100.0, echo_on_receipt=True) as fake:
        board = open_board(fake.port)   # the driver assumes the usual chip face up: x,-y,-z
        result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True, plot=False, verify_s=1.0,
                                                     settings=settings, earth_field=EarthField(48.0, 62.0)),
                               listener=events.append).run()
        board.close()
    assert result.exit_code == 0, result.message
    # the full 3-D calibration, face down as face up: the vertical hard iron and the whole field
    assert abs(result.fit.calibration.hard_iron[2] - sim.true_calibration.hard_iron[2]) < 3.0
    assert abs(result.fit.calibration.field_uT - 48.0) < 4.8
    remounts = [e for e in events if type(e).__name__ == "Remount"]
    assert len(remounts) == 1 and remounts[0].description == "lies face down"
    assert result.steps["turn"]["tilt_p95_deg"] < 10
    cal = result.fit.calibration
    assert np.allclose(fake.cal["hard_iron"], cal.hard_iron, atol=2e-3)  # chip axes = true body axes here
    error, oracle = heading_error(cal, sim)
    assert error <= 1.3 * oracle + 0.5
    rec = read_recording(result.recording_path)
    assert np.all(rec.accel[:, 2] < -5.0)   # every row, the first still's too, in the level frame
    assert "face down" in rec.metadata["mount"]


@pytest.mark.slow
def test_a_hand_held_level_turn_on_a_motioncal_board_with_the_earth_field_gives_a_3d_calibration(tmp_path):
    """A MotionCal sketch (chip z up), a hand-held level turn wobbling up to about 15°, and
    `--earth-field 50,53`: the packet written holds the vertical hard iron and the whole field, not its
    horizontal part."""
    from devices.simulated.hand import Still, Tilt, Turn
    from devices.simulated.simulate import BoardSimulator, SimulatedRecording

    board = BoardSimulator("A", seed=3, field_uT=50.0, dip_deg=53.0, hand=Hand(tilt_wobble_deg=2.0))
    board.script.extend([Still(4.0), Tilt(7.0, -5.0, 1.5), Turn(360.0, duration_s=20.0), Still(6.0)])
    full = board.read()
    sim = SimulatedRecording(full, board.metadata(), board.sensors.true_calibration, board.script.segments)
    columns = {k: full[k] for k in REQUIRED}
    tilt = np.degrees(np.arccos(np.cos(np.radians(full["roll_true"])) * np.cos(np.radians(full["pitch_true"]))))
    assert 10.0 < tilt.max() <= 15.0
    with FakeMotionCalBoard(RecordingSource(columns), rate_hz=100.0, echo_on_receipt=True) as fake:
        result = CliRunner().invoke(COMMAND, [f"serial://{fake.port}?protocol=motioncal", "--yes", "--json",
                                              "--earth-field", "50,53", "--out", str(tmp_path),
                                              "--verify-time", "1"])
    assert result.exit_code == 0, result.output
    written = fake.cal  # chip axes (x forward, y left, z up): body (x, -y, -z)
    hard_body = np.array(written["hard_iron"]) * (1, -1, -1)
    truth = sim.true_calibration
    assert abs(hard_body[2] - truth.hard_iron[2]) < 3.0
    assert abs(written["field"] - 50.0) < 5.0
    cal = read_calibration_file(tmp_path)
    error, oracle = heading_error(cal, sim)
    assert error <= 1.3 * oracle + 0.5


def read_calibration_file(folder):
    from magcal.calibration import Calibration

    return Calibration.load(next(folder.glob("calibration-*.json")))


@pytest.mark.slow
def test_without_the_earth_field_a_motioncal_board_is_turned_once_more_tipped_up(tmp_path):
    """No --earth-field or --location: after the level turn the flow asks for a circle with the board tipped up on
    an edge, the fake sketch's virtual hand does it when asked, and the packet gets the vertical hard iron and the
    whole field from the two circles."""
    from devices.simulated.board import SimulatedSource, VirtualHand
    from devices.simulated.simulate import BoardSimulator
    from magcal.session.hand import SimulatedHand

    simulator = BoardSimulator("A", seed=3, field_uT=50.0, dip_deg=53.0, hand=Hand(rate_variation=0.1))
    source = None
    virtual = VirtualHand(simulator.script, lambda: source.next_time())
    source = SimulatedSource(simulator, virtual)
    settings = SessionSettings(still_s=1.0, settle_s=0.5)
    with FakeMotionCalBoard(source, rate_hz=100.0, echo_on_receipt=True) as fake:
        board = open_board(f"serial://{fake.port}?protocol=motioncal")
        hand = SimulatedHand(virtual)
        result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True, plot=False, verify_s=1.0,
                                                     settings=settings), hand=hand).run()
        board.close()
    assert result.exit_code == 0, result.message
    assert "tilted_turn" in result.steps and result.fit.quality.get("vertical_from_tilted_circle") == 1.0
    assert ("tilt", {"roll": 30.0, "pitch": 0.0, "seconds": 1.5}) in hand.acted
    hard_body = np.array(fake.cal["hard_iron"]) * (1, -1, -1)  # chip axes x forward, y left, z up
    truth = simulator.sensors.true_calibration
    assert abs(hard_body[2] - truth.hard_iron[2]) < 3.0
    assert abs(fake.cal["field"] - 50.0) < 5.0
