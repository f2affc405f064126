"""The clock for lines without a clock: synthetic arrivals of a board's loop, read by readers of every kind."""

import numpy as np
import pytest

from devices.drivers.line_clock import LineClock


def deliver(clock, reads, printed):
    """reads: arrival times of the host's reads; printed: the lines' true print times (all delivered unless
    listed lost). Each read takes the lines printed up to its time. Returns stamps and true times of what came out."""
    stamps, truths = [], []
    i = 0
    for arrival in reads:
        batch = []
        while i < len(printed) and printed[i] <= arrival:
            batch.append(printed[i])
            i += 1
        for t, truth in clock.feed(batch, arrival):
            stamps.append(t)
            truths.append(truth)
    for t, truth in clock.flush():
        stamps.append(t)
        truths.append(truth)
    return np.array(stamps), np.array(truths)


def offset_spread(stamps, truths):
    d = stamps - truths
    return float(d.max() - d.min())


def test_a_reader_far_behind_still_gets_the_loop_times():
    printed = np.arange(0, 20, 0.01) + 0.5                  # a 100 Hz loop
    reads = list(np.arange(0.5, 5, 0.01)) + [12.0] + list(np.arange(12.0, 21.0, 0.01))  # away 7 s, then 700 lines
    stamps, truths = deliver(LineClock(100.0), reads, printed)
    assert len(stamps) == len(printed)
    assert offset_spread(stamps, truths) < 0.012
    assert np.all(np.diff(stamps) > 0)


def test_the_clock_follows_a_board_slower_than_nominal():
    printed = np.arange(0, 30, 1 / 91.0)                    # the sketch's loop is slower than delay(10) alone
    reads = np.arange(0, 30.2, 0.023) + 0.003
    clock = LineClock(100.0)
    stamps, truths = deliver(clock, reads, printed)
    assert abs(clock.period - 1 / 91.0) < 2e-5
    late = truths > 5.0                                     # once the rate is known, no drift at all
    assert offset_spread(stamps[late], truths[late]) < 0.03
    assert clock.gaps == [] and clock.lost_lines == 0


def test_lost_lines_are_a_gap_at_the_right_place():
    printed = np.arange(0, 12, 0.01)
    lost = (printed > 5.0) & (printed <= 5.8)                # 80 lines dropped by the link
    reads = np.arange(0, 12.2, 0.02)
    clock = LineClock(100.0)
    kept = printed[~lost]
    stamps, truths = deliver(clock, reads, kept)
    assert len(clock.gaps) == 1 and abs(clock.gaps[0].lines - 80) <= 1
    assert not clock.gaps[0].lost and clock.lost_lines == 0  # the host read all along and saw no broken line
    assert abs(clock.gaps[0].t - 5.8) < 0.03
    assert offset_spread(stamps, truths) < 0.025
    gz = np.ones_like(stamps)                               # turning at 1 rad/s: the yaw integral bridges the gap
    assert abs(np.sum(gz[1:] * np.diff(stamps)) - (truths[-1] - truths[0])) < 0.03


def test_a_full_buffer_read_late_puts_the_gap_after_it():
    printed = np.arange(0, 10, 0.01)
    # the reader is away 3 s: the buffer keeps the first 1.5 s of lines, the next 1.5 s are dropped
    lost = (printed > 4.5) & (printed <= 6.0)
    reads = list(np.arange(0, 3.0, 0.02)) + list(np.arange(6.0, 10.2, 0.02))
    clock = LineClock(100.0)
    stamps, truths = deliver(clock, reads, printed[~lost])
    assert len(clock.gaps) == 1 and abs(clock.gaps[0].lines - 150) <= 2 and clock.gaps[0].lost
    assert offset_spread(stamps, truths) < 0.03


def test_a_late_delivery_is_not_a_gap():
    printed = np.arange(0, 8, 0.01)
    delay = np.where((printed > 3.0) & (printed < 3.1), 0.15, 0.001)  # ten lines held up 150 ms in the link
    arrivals = np.maximum.accumulate(printed + delay)
    clock = LineClock(100.0)
    stamps, truths = [], []
    for arrival, truth in zip(arrivals, printed):
        for t, x in clock.feed([truth], arrival):
            stamps.append(t)
            truths.append(x)
    stamps, truths = np.array(stamps), np.array(truths)
    assert clock.gaps == [] and len(stamps) == len(printed)
    assert offset_spread(stamps, truths) < 0.01


# --- free-running sketches: a drifting loop, a byte-limited link, pauses, a host that reads when it can ----------


def free_running_loop(rate_hz, seconds, drift=0.02, seed=0, line_bytes=(90, 115), pauses=(), slow_from=None):
    """Print times and line sizes of a sketch's loop() (Adafruit_AHRS calibration.ino: reads, prints, delay(10)):
    the rate wanders by `drift` (slowly, plus jitter); `pauses` are (at, seconds) where it prints nothing (an
    EEPROM write); from `slow_from` on its lines are 7 bytes longer and, on a 115200-baud AVR, each costs 0.6 ms."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi)
    t, times, sizes = 0.0, [], []
    pauses = list(pauses)
    while t < seconds:
        longer = slow_from is not None and t >= slow_from
        times.append(t)
        sizes.append(int(rng.integers(*line_bytes)) + (7 if longer else 0))
        wander = 1 + drift * np.sin(2 * np.pi * t / 23.0 + phase) + 0.002 * rng.standard_normal()
        t += wander / rate_hz + (7 / 11520 if longer else 0.0)
        for at, length in list(pauses):
            if times[-1] < at <= t:
                t += length
                pauses.remove((at, length))
    return np.array(times), np.array(sizes)


def host_reads(printed, sizes, byte_rate=None, poll=(0.005, 0.03), away=(), seed=1, latency=0.002):
    """When each line reaches the host (its bytes one after another on a byte-limited link) and the host's reads
    as (start, end): it polls every few ms, and is `away` (at, seconds) doing something else (fitting)."""
    rng = np.random.default_rng(seed)
    arrivals = printed.astype(float).copy()
    if byte_rate:
        free = 0.0
        for i, (p, n) in enumerate(zip(printed, sizes)):
            free = max(free, p) + n / byte_rate
            arrivals[i] = free
    arrivals += latency
    reads, t, away = [], 0.0, list(away)
    while t < arrivals[-1] + 0.5:
        start = t
        for at, length in list(away):
            if start >= at:
                start += length
                away.remove((at, length))
        t = start + rng.uniform(*poll)
        reads.append((start, t))
    return arrivals, reads


def run_clock(clock, printed, sizes, arrivals, reads, kept=None, broken_after=()):
    """Feed the reads; kept: which lines the link delivered; broken_after: print times after which the next read
    holds a broken line. Returns stamps and the true print times of what came out."""
    order = np.nonzero(np.ones(len(printed), bool) if kept is None else kept)[0]
    j, out, broken = 0, [], sorted(broken_after)
    for start, end in reads:
        lines, nbytes = [], []
        while j < len(order) and arrivals[order[j]] <= end:
            lines.append(printed[order[j]])
            nbytes.append(sizes[order[j]])
            j += 1
        bad = 0
        while broken and lines and broken[0] < lines[-1]:
            broken.pop(0)
            bad += 1
        out += clock.feed(lines, end, sizes=nbytes, since=start, broken=bad)
    out += clock.flush()
    return np.array([t for t, _ in out]), np.array([x for _, x in out])


@pytest.mark.parametrize("rate_hz", [20, 45, 62, 100, 200])
def test_the_gyro_angle_of_a_minute_turn_is_kept_at_any_rate_with_drift(rate_hz):
    """A 60 s turn at 6 deg/s, a sketch loop 2 % off and wandering, a host away 2 s and 0.7 s (fitting, plotting):
    the gyro angle from the stamps within 1 % (the old clock stamped a 20 Hz minute as 24-29 s)."""
    printed, sizes = free_running_loop(rate_hz, 60.0, seed=rate_hz)
    arrivals, reads = host_reads(printed, sizes, away=[(20.0, 2.0), (40.0, 0.7)], seed=rate_hz)
    clock = LineClock(100.0)
    stamps, truths = run_clock(clock, printed, sizes, arrivals, reads)
    assert len(stamps) == len(printed) and np.all(np.diff(stamps) > 0)
    rate = np.radians(6.0)
    angle = np.sum(rate * np.diff(stamps))
    assert abs(angle - rate * (truths[-1] - truths[0])) < 0.01 * rate * 60.0
    assert clock.lost_lines == 0 and clock.gaps == []
    assert offset_spread(stamps, truths) < 0.03 + 1.0 / rate_hz   # a period or so, never a jump


def test_the_first_lines_are_stamped_at_the_rate_they_come_not_the_nominal_one():
    """The Adafruit sketch on an AVR runs about 62 loops/s: the old clock stamped the first ~80 rows at 100 Hz and
    then jumped 0.5 s, breaking the first still. Now no step between stamps is far from the loop's own."""
    printed, sizes = free_running_loop(62.1, 10.0, seed=3)
    arrivals, reads = host_reads(printed, sizes, byte_rate=11520, seed=3)
    stamps, truths = run_clock(LineClock(100.0, byte_rate=11520), printed, sizes, arrivals, reads)
    steps, true_steps = np.diff(stamps), np.diff(truths)
    assert np.max(np.abs(steps - true_steps)) < 0.5 * np.median(true_steps)
    assert offset_spread(stamps[:100], truths[:100]) < 0.02


def test_an_avr_link_that_slows_with_longer_lines_loses_nothing():
    """At 115200 baud the loop slows from 62.1 to 59.7 loops/s when the lines get longer in the turn."""
    printed, sizes = free_running_loop(62.1, 40.0, seed=5, slow_from=10.0)
    arrivals, reads = host_reads(printed, sizes, byte_rate=11520, seed=5, away=[(25.0, 1.5)])
    clock = LineClock(100.0, byte_rate=11520)
    stamps, truths = run_clock(clock, printed, sizes, arrivals, reads)
    late = truths > 15
    assert 59.0 < 1 / np.median(np.diff(truths[late])) < 60.5     # the slower loop is the sketch's, truly
    assert clock.lost_lines == 0 and clock.gaps == []
    assert offset_spread(stamps, truths) < 0.05


def test_an_eeprom_write_is_a_pause_not_lost_lines():
    """saveCalibration() stops the loop for 0.28 s while the host keeps reading: the gap is bridged, costs nothing."""
    printed, sizes = free_running_loop(62.1, 12.0, seed=6, pauses=[(6.0, 0.28)])
    arrivals, reads = host_reads(printed, sizes, byte_rate=11520, seed=6)
    clock = LineClock(100.0, byte_rate=11520)
    stamps, truths = run_clock(clock, printed, sizes, arrivals, reads)
    assert clock.lost_lines == 0 and len(clock.gaps) == 1 and not clock.gaps[0].lost
    assert abs(clock.paused_s - 0.28) < 0.03
    assert offset_spread(stamps, truths) < 0.04


def test_lines_dropped_while_the_host_was_away_are_counted_within_ten_percent():
    """The host is away 3 s; the buffer keeps the first 1.2 s of lines and drops the rest."""
    printed, sizes = free_running_loop(85.0, 15.0, seed=7)
    arrivals, reads = host_reads(printed, sizes, seed=7, away=[(6.0, 3.0)])
    kept = ~((printed > 7.2) & (printed < 9.03))  # full until the host reads it again
    clock = LineClock(100.0)
    stamps, truths = run_clock(clock, printed, sizes, arrivals, reads, kept=kept)
    dropped = int(np.sum(~kept))
    assert len(clock.gaps) == 1 and clock.gaps[0].lost
    assert abs(clock.lost_lines - dropped) <= 0.1 * dropped
    assert offset_spread(stamps, truths) < 0.05


def test_lines_lost_on_a_link_the_host_was_reading_count_when_a_broken_line_shows_it():
    """Bytes lost mid-line (a bridge overrun) leave a broken line: that gap is lost lines. The same silence with
    clean lines around it is the board pausing."""
    printed, sizes = free_running_loop(85.0, 12.0, seed=8)
    arrivals, reads = host_reads(printed, sizes, seed=8)
    kept = ~((printed > 6.0) & (printed < 6.5))
    clock = LineClock(100.0)
    run_clock(clock, printed, sizes, arrivals, reads, kept=kept, broken_after=[6.0])
    dropped = int(np.sum(~kept))
    assert abs(clock.lost_lines - dropped) <= 0.1 * dropped and clock.gaps[0].lost
    quiet = LineClock(100.0)
    run_clock(quiet, printed, sizes, arrivals, reads, kept=kept)
    assert quiet.lost_lines == 0 and len(quiet.gaps) == 1 and not quiet.gaps[0].lost
