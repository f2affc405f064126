"""Whole guided sessions against fake sketches that run as the real ones do (tests/doubles/motioncal_board.py
presets: a free-running loop with drift, a baud-limited AVR link, an EEPROM write that pauses the output): no false
"lost in transit" and no false "hold it still"; a link that really loses lines is reported with the right count."""

import re

import pytest

from devices.registry import open_board
from devices.simulated.board import RecordingSource
from magcal.session import GuidedSession, SessionOptions, SessionSettings
from tests.doubles.motioncal_board import FakeMotionCalBoard
from tests.magcal.test_calibrate_devices import heading_error, pre_rolled_turn

# The session's own still (magcal.session.machine.SessionSettings.still_s): the closing still must outlast
# magcal.fit.closure.MIN_STILL_S after the still mask trims the turn's settle, or the closure cannot take out the
# drift a swaying hand leaves in the opening still's gyro bias. With 1.0 s it measured 0.75 s, the closure stayed
# off and the adafruit_avr heading error was 8.8 degrees against the oracle's 4.1.
SESSION_STILL_S = 2.0


def run_session(fake, tmp_path, still_s=SESSION_STILL_S):
    warnings = []
    with fake:
        board = open_board(fake.port)
        try:
            result = GuidedSession(board, SessionOptions(out_dir=tmp_path, yes=True, plot=False, verify_s=1.0,
                                                         settings=SessionSettings(still_s=still_s, settle_s=0.5)),
                                   listener=lambda e: warnings.append(e.text) if type(e).__name__ == "Warning"
                                   else None).run()
        finally:
            board.close()
    return result, warnings, board


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["adafruit_avr", "adafruit_samd", "pjrc_teensy"])
def test_a_session_on_a_real_sketchs_timing_warns_of_nothing_and_fits_as_well_as_offline(preset, tmp_path):
    # stills long enough for the session's 2 s still and its settle, with the hand's sway
    sim, columns = pre_rolled_turn(pre_roll_s=0.5, still_s=3.5, end_still_s=7.0)
    fake = getattr(FakeMotionCalBoard, preset)(RecordingSource(columns), seed=4)
    result, warnings, board = run_session(fake, tmp_path)
    assert result.exit_code == 0, result.message
    assert not any("lost in transit" in w or "moving" in w for w in warnings), warnings
    assert board.dropped_samples == 0   # (the pty does drop lines while nobody streams: the fit, the write)
    assert result.write["committed"] and result.write["verified"] and fake.packets_received == 1
    assert board.offsets_sent_from["gyro"] == "measured"   # the zero rate of the first still, not the echo
    # the turn's time is right: the gyro sweeps the recorded turn (360 degrees less the settle at its ends)
    assert 340.0 < result.steps["turn"]["swept_deg"] < 370.0
    # and the heading is as good as the other MotionCal sessions' (tests/magcal/test_calibrate_devices.py)
    error, oracle = heading_error(result.fit.calibration, sim)
    assert error <= 1.3 * oracle + 0.5, (error, oracle)
    sent = [t for t, _ in fake.sent]
    assert 40.0 < (len(sent) - 1) / (sent[-1] - sent[0]) < 120.0   # the sketch really ran free, below 100 Hz


@pytest.mark.slow
def test_a_link_that_loses_lines_is_reported_with_the_count(tmp_path):
    sim, columns = pre_rolled_turn(pre_roll_s=0.5)
    # the link loses 0.6 s while the session waits for a tilted circle
    fake = FakeMotionCalBoard.adafruit_samd(RecordingSource(columns), seed=2, lose=[(15.0, 15.6)])
    result, warnings, board = run_session(fake, tmp_path, still_s=1.0)  # the loss window is timed for a 1 s still
    assert result.exit_code == 0, result.message
    lost = [w for w in warnings if "lost in transit" in w]
    assert len(lost) == 1, warnings
    count = int(re.match(r"(\d+) samples", lost[0]).group(1))
    assert fake.lines_lost > 30 and abs(count - fake.lines_lost) <= 0.1 * fake.lines_lost, (count, fake.lines_lost)
