"""The clock for lines without a clock: synthetic arrivals of a board's loop, read by readers of every kind."""

import numpy as np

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
    assert len(clock.gaps) == 1 and abs(clock.gaps[0].lines - 150) <= 2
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
