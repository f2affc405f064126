"""Sample times for a board whose lines carry no clock (MotionCal `Raw:` lines).

How such a sketch runs (Adafruit_AHRS examples/calibration/calibration.ino, PJRC NXPMotionSense
CalibrateSensors.ino): loop() reads the sensors, prints a `Raw:` line (and `Uni:`, `Cal1:`, `Cal2:` lines), takes
calibration bytes and waits (`delay(10)`, or for the sensor's next reading). Nothing paces it but itself, so
- its rate is whatever the reads, prints and the delay add up to (10 to 1000 lines/s), and it drifts;
- on a UART link (an AVR board at 115200 baud) Serial.print blocks once its 64-byte buffer is full, so longer lines
  make a slower loop (62.1 -> 59.7 loops/s during a turn), and the link carries at most baud/10 bytes/s;
- it pauses: an EEPROM write after a calibration packet (0.28 s on an AVR), a busy board.

Arrival times are no clock either: a reader that falls behind gets many lines at once. So the clock is a
phase-locked loop on the lines:
- each line is predicted one period after the one before (and never sooner than its bytes take on the link);
- no line is stamped later than it could have arrived (the read's arrival, less the bytes after it on the link):
  the freshest line of a read arrives within a few ms of printing, however long the reader was away;
- the lower envelope of (arrival - stamp) over the last second says how much the clock runs early; it is slewed in
  gradually and the period follows it (a PI loop), so there are no jumps and a drifting rate is followed;
- the first lines are held until the rate is measured from them (WARM_S), so no line is stamped at a nominal rate;
- a lag that stays above `gap_s` for `confirm_s` is a gap: the board printed nothing there, or lines were lost. It
  is bridged in time (stamps follow arrival again) and recorded in `gaps`. It is called lost only on evidence: the
  host was not reading then (so a full buffer may have dropped lines), or broken lines came with it. A gap the
  host watched while reading is a pause (the board printed nothing): it costs no lines.
A lag that goes away again was only a late delivery.

Written by hand: this is the timing of one line protocol, not something a library does.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

WARM_S = 0.5            # the first lines are held this long (arrival) to measure the rate from them ...
WARM_LINES = 6          # ... and until this many lines came (a 10 Hz loop)
WARM_MAX_S = 2.0        # ... but never longer
WARM_MAX_LINES = 200    # ... nor for more lines (a burst, a replay played fast)
ENVELOPE_S = 0.5        # the lag's lower envelope over this much arrival time
PHASE_TAU_S = 0.4       # an early clock is slewed in with this time constant
RATE_SPAN_S = 8.0       # the period is the slope under the freshest reads of this much arrival time ...
RATE_MIN_SPAN_S = 1.0   # ... once they span this much
RATE_EVERY_S = 0.2      # ... fitted again this often
MAX_SLEW = 0.25         # at most this fraction of a period is added to one line's step
AWAY_S = 0.25           # feeds further apart than this (with no `since`) mean the host was not reading between
MIN_PERIOD_S, MAX_PERIOD_S = 1 / 2000.0, 1 / 5.0
BIG_BATCH_S = 0.25      # a burst of held reads with more than this many seconds of lines was a full buffer


@dataclass(frozen=True)
class Gap:
    t: float            # the stamp of the first line after the gap
    lines: int          # loops the gap stands for (at the rate then)
    lost: bool = True   # True: lines were lost (evidence); False: the board paused (printed nothing)


class LineClock:
    """feed(items, arrival) -> [(t, item)] ready to hand out (held back at the start and while a gap is confirmed).

    nominal_rate_hz is only where the rate search starts. byte_rate: the link's bytes per second where it may limit
    (a UART's baud / 10), None for a link faster than any sketch prints (native USB); a link seen carrying more
    than that is taken as not limiting.
    """

    def __init__(self, nominal_rate_hz: float, gap_s: float | None = None, confirm_s: float = 0.3,
                 byte_rate: float | None = None):
        self.nominal_period = 1.0 / float(nominal_rate_hz)
        self.period = self.nominal_period
        self._gap_s = gap_s
        self.confirm_s = confirm_s
        self.byte_rate = float(byte_rate) if byte_rate else math.inf
        self.gaps: list[Gap] = []
        self.lost_lines = 0
        self.paused_s = 0.0
        self._last_t: float | None = None      # the last stamp handed out
        self._last_arrival: float | None = None
        self._listening_from = -math.inf        # the host has been reading without a break since then
        self._broken = 0                        # broken lines seen since the last good one
        self._warm: list[tuple[list[Any], list[float], float]] = []
        self._held: list[tuple[list[Any], list[float], float, float]] = []  # (items, sizes, arrival, listening)
        self._envelope: deque[tuple[float, float]] = deque()  # (arrival, lag + correction at the time)
        self._correction = 0.0                  # total slew and pull-back so far
        self._bytes = 0.0
        self._lines = 0
        self._fitted_at = -math.inf
        self._index = 0                         # line number (gaps included) of the next line
        self._rate_points: deque[tuple[int, float]] = deque()  # (line number, latest print time) of fresh reads

    @property
    def gap_s(self) -> float:
        return self._gap_s if self._gap_s is not None else max(5 * self.period, 0.06)

    # --- input --------------------------------------------------------------------------------------------

    def feed(self, items: Sequence[Any], arrival: float, *, sizes: Sequence[float] | None = None,
             tail: float = 0.0, since: float | None = None, broken: int = 0) -> list[tuple[float, Any]]:
        """One read: its lines (oldest first), when it returned, and optionally each line's bytes since the line
        before (sizes), the bytes after the last line (tail), when the read began (since: the host was reading
        from then on) and how many broken lines it held. An empty read says the host was reading."""
        items = list(items)
        self._note_listening(arrival, since)
        self._broken += broken
        if not items:
            return self._resolve(arrival) if self._held else []
        sizes = [float(s) for s in sizes] if sizes is not None else [0.0] * len(items)
        self._bytes += sum(sizes)
        self._lines += len(items)
        upper = self._upper_bounds(sizes, tail, arrival)
        if self._last_t is None:
            self._warm.append((items, upper, arrival))
            return self._warm_up(arrival)
        if self._held:
            self._held.append((items, upper, arrival, self._listening_from))
            return self._resolve(arrival)
        steps = self._steps(sizes)
        lag = upper[-1] - (self._last_t + sum(steps))
        if lag > self.gap_s:
            self._held.append((items, upper, arrival, self._listening_from))
            return []
        return self._stamp(items, upper, steps, arrival)

    def flush(self) -> list[tuple[float, Any]]:
        """Hand out what is held (at the end of a stream), without deciding about a gap."""
        out = []
        if self._warm:
            out += self._end_warm_up()
        held, self._held = self._held, []
        for items, upper, arrival, _ in held:
            out += self._stamp(items, upper, self._steps_for(len(items)), arrival, measure=False)
        return out

    def _note_listening(self, arrival: float, since: float | None) -> None:
        previous = self._last_arrival
        if since is None:
            since = previous if previous is not None and arrival - previous <= AWAY_S else arrival
        if previous is None or since > previous + 0.05:   # a break between the reads: the host was elsewhere
            self._listening_from = since
        self._last_arrival = arrival

    def _upper_bounds(self, sizes: list[float], tail: float, arrival: float) -> list[float]:
        """The latest each line can have been printed: the bytes after it still had to cross the link."""
        rate = self.byte_rate
        upper = [0.0] * len(sizes)
        t = arrival - tail / rate
        for i in range(len(sizes) - 1, -1, -1):
            upper[i] = t
            t -= sizes[i] / rate
        return upper

    def _steps(self, sizes: list[float]) -> list[float]:
        return [max(self.period, s / self.byte_rate) for s in sizes]

    def _steps_for(self, n: int) -> list[float]:
        return [self.period] * n

    # --- start --------------------------------------------------------------------------------------------

    def _warm_up(self, arrival: float) -> list:
        first = self._warm[0][2]
        lines = sum(len(items) for items, _, _ in self._warm)
        if (arrival - first >= WARM_MAX_S or (arrival - first >= WARM_S and lines >= WARM_LINES)
                or lines >= WARM_MAX_LINES):
            return self._end_warm_up()
        return []

    def _end_warm_up(self) -> list:
        """The rate from the held reads (the slope through the freshest line of each), the lines stamped on it."""
        warm, self._warm = self._warm, []
        points, k = [], 0
        for items, upper, _ in warm:
            k += len(items)
            points.append((k - 1, upper[-1]))
        # arrivals that span almost no time are no clock (a replay played fast): the nominal rate stays
        if len(points) >= 2 and points[-1][0] > points[0][0] and points[-1][1] - points[0][1] >= WARM_S / 4:
            slope = _lower_envelope_slope(points)
            if slope is not None:
                self.period = min(MAX_PERIOD_S, max(MIN_PERIOD_S, slope))
        start = min(u - i * self.period for i, u in points)   # the lower envelope: the freshest reads
        self._last_t = start - self.period
        out = []
        for items, upper, arrival in warm:
            out += self._stamp(items, upper, self._steps_for(len(items)), arrival, measure=False)
            self._rate_points.append((self._index - 1, upper[-1]))
        return out

    # --- stamping -----------------------------------------------------------------------------------------

    def _stamp(self, items, upper, steps, arrival, measure=True) -> list:
        assert self._last_t is not None
        last = self._last_t
        err = self._early_by(arrival)
        n = len(items)
        slew = min(err * sum(steps) / PHASE_TAU_S, MAX_SLEW * sum(steps), max(err, 0.0)) if measure else 0.0
        predicted, t = [], last
        for step in steps:
            t += step + slew / n
            predicted.append(t)
        # backwards from the freshest line: no line later than its bound, nor closer to the next than a step
        bound = [0.0] * n
        b = upper[-1]
        for i in range(n - 1, -1, -1):
            b = min(b, upper[i])
            bound[i] = b
            b -= steps[i]
        stamps = [min(p, q) for p, q in zip(predicted, bound)]
        pulled = predicted[-1] - stamps[-1]     # > 0: the clock ran late and is pulled back to arrival
        if stamps[0] <= last:                    # pulled back past the line before: spread them after it
            end = max(stamps[-1], last + 1e-6 * n)
            stamps = [last + (i + 1) * (end - last) / n for i in range(n)]
        for i in range(1, n):
            if stamps[i] <= stamps[i - 1]:
                stamps[i] = stamps[i - 1] + 1e-6
        self._last_t = stamps[-1]
        self._index += n
        if measure:
            self._correction += slew - pulled
            lag = upper[-1] - stamps[-1]
            if lag <= self.gap_s:  # a stale read (a late delivery, a burst of old lines) says nothing of the rate
                self._envelope.append((arrival, lag + self._correction))
                self._rate_points.append((self._index - 1, upper[-1]))
                self._fit_period(arrival)
            self._check_byte_rate()
        self._broken = 0
        return list(zip(stamps, items))

    def _fit_period(self, arrival: float) -> None:
        """The period: the slope under the freshest reads' (line number, arrival) over the last RATE_SPAN_S."""
        points = self._rate_points
        while points and arrival - points[0][1] > RATE_SPAN_S:
            points.popleft()
        if arrival - self._fitted_at < RATE_EVERY_S:
            return
        self._fitted_at = arrival
        if len(points) < 8 or points[-1][1] - points[0][1] < RATE_MIN_SPAN_S:
            return
        if len(points) > 400:  # thin a fast board's points: the hull needs the shape, not every read
            step = len(points) // 200
            sample = [points[i] for i in range(0, len(points) - 1, step)] + [points[-1]]
        else:
            sample = list(points)
        slope = _lower_envelope_slope(sample)
        if slope is not None and 0.5 * self.period < slope < 2.0 * self.period:
            self.period = min(MAX_PERIOD_S, max(MIN_PERIOD_S, slope))

    def _early_by(self, arrival: float) -> float:
        """How much the clock runs early: the smallest lag of the last ENVELOPE_S, in today's terms."""
        env = self._envelope
        while env and arrival - env[0][0] > ENVELOPE_S:
            env.popleft()
        if not env:
            return 0.0
        return max(0.0, min(v for _, v in env) - self._correction)

    def _check_byte_rate(self) -> None:
        """A link seen carrying more than its byte rate does not limit (a native-USB board at any baud)."""
        if math.isfinite(self.byte_rate) and self._lines > 50:
            carried = self._bytes / self._lines / self.period
            if carried > 1.1 * self.byte_rate:
                self.byte_rate = math.inf

    # --- gaps -----------------------------------------------------------------------------------------------

    def _resolve(self, arrival: float) -> list:
        """While every held read lags, wait confirm_s; then the lag is a gap."""
        assert self._last_t is not None
        lags, t = [], self._last_t
        for items, upper, _, _ in self._held:
            t += self.period * len(items)
            lags.append(upper[-1] - t)
        if min(lags) <= self.gap_s:          # only a late delivery: stamp them in order
            return self._release(arrival)
        if arrival - self._held[0][2] < self.confirm_s:
            return []
        gap = min(lags)
        at = self._gap_position()
        before, after = self._held[:at], self._held[at:]
        self._held = []
        out = []
        for items, upper, a, _ in before:
            out += self._stamp(items, upper, self._steps_for(len(items)), a, measure=False)
        lines = max(1, int(round(gap / self.period)))
        start = self._last_t
        listening = after[0][3]
        lost = self._broken > 0 or listening > start + self.period
        self.gaps.append(Gap(start + gap + self.period, lines, lost))
        if lost:
            self.lost_lines += lines
        else:
            self.paused_s += gap
        self._last_t = start + gap
        self._index += lines
        self._envelope.clear()
        self._rate_points.clear()   # a pause is no loop: the slope starts again after it
        for items, upper, a, _ in after:
            out += self._stamp(items, upper, self._steps_for(len(items)), a)
        return out

    def _release(self, arrival: float) -> list:
        held, self._held = self._held, []
        out = []
        for items, upper, a, _ in held:
            out += self._stamp(items, upper, self._steps_for(len(items)), a)
        return out

    def _gap_position(self) -> int:
        """Index of the first held read after the gap.

        The lag alone cannot place it. A buffer that filled while nobody read comes back as a burst of reads, each
        with far more lines than the board printed since the read before: what was dropped came after that burst.
        Otherwise the board (or the link) went quiet before the first held read.
        """
        held, p = self._held, self.period
        end, lines = 1, len(held[0][0])
        while end < len(held):
            dt = held[end][2] - held[end - 1][2]
            if len(held[end][0]) <= 2 + 2 * dt / p:  # no more lines than the board printed meanwhile: fresh
                break
            lines += len(held[end][0])
            end += 1
        return end if lines * p > BIG_BATCH_S and end < len(held) else 0


def _lower_envelope_slope(points: list[tuple[int, float]]) -> float | None:
    """Slope of the line under (line number, latest print time) points that touches the lowest ones: the
    lower convex hull's edge across the middle of the span (late reads sit above it, not below)."""
    hull: list[tuple[int, float]] = []
    for p in points:
        while len(hull) >= 2 and _cross(hull[-2], hull[-1], p) <= 0:
            hull.pop()
        hull.append(p)
    if len(hull) < 2:
        return None
    mid = 0.5 * (points[0][0] + points[-1][0])
    for a, b in zip(hull, hull[1:]):
        if a[0] <= mid <= b[0] and b[0] > a[0]:
            return (b[1] - a[1]) / (b[0] - a[0])
    a, b = hull[0], hull[-1]
    return (b[1] - a[1]) / (b[0] - a[0]) if b[0] > a[0] else None


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
