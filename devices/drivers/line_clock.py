"""Sample times for a board whose lines carry no clock (MotionCal `Raw:` lines).

Arrival times are no clock: a reader that falls behind gets many lines at once, and stamping them at arrival squeezes
seconds of turn into one instant (integrating gz over such times loses most of the turn). The board's loop is
regular, so the n-th line since the start is stamped t0 + n * period, where
- the period starts at the board's nominal rate and then follows its true rate: the slope of the lower envelope of
  arrival against line number (a line never arrives before it was printed, and the freshest line of a read arrives
  within a few ms of printing, however long the reader was away);
- t0 is anchored to arrival: no line is stamped later than it arrived;
- once the rate is measured (after MIN_FIT_SPAN_S), a line count that lags arrival by more than `gap_s` for
  `confirm_s` means lines were lost (a full buffer) or the board stopped printing for a while: the count jumps by
  the missing lines there, so the gyro integral bridges the gap instead of losing it, and the gap is recorded in
  `gaps`. A lag that goes away again was only a late delivery.

Written by hand: this is the timing of one line protocol, not something a library does.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

ENVELOPE_WINDOW_S = 0.25   # one lower-envelope point per this much arrival time
ENVELOPE_SPAN_S = 30.0     # the period is fitted over this much of the recent envelope
MIN_FIT_SPAN_S = 1.0       # ... once it spans this much
BIG_BATCH_S = 0.25         # a burst of held reads with more than this many seconds of lines was a full buffer


@dataclass(frozen=True)
class Gap:
    t: float        # the stamp of the first line after the gap
    lines: int      # lines missing (or loops the board did not print)


class LineClock:
    """feed(items, arrival) -> [(t, item)] ready to hand out (held back only while a gap is being confirmed)."""

    def __init__(self, nominal_rate_hz: float, gap_s: float | None = None, confirm_s: float = 0.3):
        self.nominal_period = 1.0 / float(nominal_rate_hz)
        self.period = self.nominal_period
        self.gap_s = gap_s if gap_s is not None else max(4 * self.nominal_period, 0.04)
        self.confirm_s = confirm_s
        self.gaps: list[Gap] = []
        self.lost_lines = 0
        self._t0 = 0.0           # stamp of line 0 (set by the first feed)
        self._next = 0           # index of the next line (gaps included)
        self._last_t: float | None = None
        self._started = False
        self._held: list[tuple[int, list[Any], float]] = []   # [(first index, items, arrival)]
        # (index of the last line of a read, its arrival): the freshest read per window
        self._envelope: deque[tuple[int, float]] = deque()
        # (window start, index, arrival) of the freshest read in the current window
        self._window: tuple[float, int, float] | None = None
        self._fitted = False     # the period has been measured

    def stamp(self, index: int) -> float:
        return self._t0 + index * self.period

    def _lag(self, last_index: int, arrival: float) -> float:
        return arrival - self.stamp(last_index)

    def feed(self, items, arrival: float) -> list:
        items = list(items)
        if not items:
            return []
        first = self._next
        self._next += len(items)
        last = self._next - 1
        if not self._started:
            self._started = True
            self._t0 = arrival - last * self.period
        lag = self._lag(last, arrival)
        if lag < 0:  # printed later than the clock says it arrived: the clock runs late; pull it back
            self._t0 += lag
            lag = 0.0
        if lag > self.gap_s and self._fitted:  # before the rate is known, a lag may be a slower board
            self._held.append((first, items, arrival))
            return self._resolve(arrival)
        out = self._release_held() + self._emit(first, items)
        self._add_envelope(last, arrival)
        return out

    def flush(self) -> list:
        """Hand out what is held (at the end of a stream), without deciding about a gap."""
        return self._release_held()

    # --- gaps -----------------------------------------------------------------------------------------------

    def _resolve(self, arrival: float) -> list:
        """While every held read lags, wait confirm_s; then the lag is missing lines."""
        if arrival - self._held[0][2] < self.confirm_s:
            return []
        lag = min(self._lag(f + len(items) - 1, a) for f, items, a in self._held)
        missing = int(round(lag / self.period))
        if missing <= 0:
            return self._release_held()
        at = self._gap_position()
        shifted = [(f + (missing if i >= at else 0), items, a) for i, (f, items, a) in enumerate(self._held)]
        self._held = shifted
        self._next += missing
        self.lost_lines += missing
        self.gaps.append(Gap(self.stamp(shifted[at][0]), missing))
        for f, items, a in shifted:
            self._add_envelope(f + len(items) - 1, a)
        return self._release_held()

    def _gap_position(self) -> int:
        """Index of the first held read after the gap.

        The lag alone cannot place it. A buffer that filled while nobody read comes back as a burst of reads, each
        with far more lines than the board printed since the read before: what was dropped came after that burst.
        Otherwise the board (or the link) went quiet before the first held read.
        """
        held, p = self._held, self.period
        end, lines = 1, len(held[0][1])
        while end < len(held):
            dt = held[end][2] - held[end - 1][2]
            if len(held[end][1]) <= 2 + 2 * dt / p:  # no more lines than the board printed meanwhile: fresh
                break
            lines += len(held[end][1])
            end += 1
        return end if lines * p > BIG_BATCH_S and end < len(held) else 0

    def _release_held(self) -> list:
        out = []
        for first, items, _ in self._held:
            out += self._emit(first, items)
        self._held = []
        return out

    def _emit(self, first: int, items) -> list:
        out = []
        for i, item in enumerate(items):
            t = self.stamp(first + i)
            if self._last_t is not None and t <= self._last_t:
                t = self._last_t + 1e-6  # a clock pulled back a little must still run forward
            self._last_t = t
            out.append((t, item))
        return out

    # --- the board's true rate ------------------------------------------------------------------------------

    def _add_envelope(self, last: int, arrival: float) -> None:
        w = self._window
        if w is None or arrival - w[0] >= ENVELOPE_WINDOW_S:
            if w is not None:
                self._envelope.append((w[1], w[2]))
                while self._envelope and arrival - self._envelope[0][1] > ENVELOPE_SPAN_S:
                    self._envelope.popleft()
                self._fit_period(last)
            self._window = (arrival, last, arrival)
        elif arrival - last * self.nominal_period < w[2] - w[1] * self.nominal_period:
            self._window = (w[0], last, arrival)

    def _fit_period(self, current: int) -> None:
        env = self._envelope
        if len(env) < 4 or env[-1][1] - env[0][1] < MIN_FIT_SPAN_S:
            return
        ks = [k for k, _ in env]
        ts = [a for _, a in env]
        mk, mt = sum(ks) / len(ks), sum(ts) / len(ts)
        skk = sum((k - mk) ** 2 for k in ks)
        if skk <= 0:
            return
        slope = sum((k - mk) * (a - mt) for k, a in zip(ks, ts)) / skk
        if not 0.5 * self.nominal_period < slope < 2.0 * self.nominal_period:
            return   # not a plausible rate for this board: keep the one we have
        keep = self.stamp(current)
        self.period = slope
        self._fitted = True
        # Lower envelope: the freshest reads sit lowest; anchor there, but never jump the current line backwards
        # by more than the fit moved it (continuity of the stamps).
        t0 = min(a - k * slope for k, a in env)
        self._t0 = max(t0, keep - current * slope - 0.5 * self.gap_s)
