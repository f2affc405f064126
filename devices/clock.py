"""The one clock interface of the devices layer: `monotonic()` and `sleep(seconds)`, real or virtual.

Drivers that poll (I2C), the simulated board's firmware and a replayed I2C session all take a Clock, so a test or a
`sim://` session runs on virtual time (it moves only when something sleeps or advances it, and nothing waits),
while a real board runs on the host's monotonic clock. Sample stamping from line counts is another idea and lives in
devices.drivers.line_clock.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    virtual: bool  # True: time moves only when told to (sleep/advance), never with the wall clock

    def monotonic(self) -> float:
        """Seconds on a clock that never goes backwards."""
        ...

    def sleep(self, seconds: float) -> None:
        """Let `seconds` pass."""
        ...


class SystemClock:
    """The host's monotonic clock."""

    virtual = False

    def monotonic(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(max(0.0, float(seconds)))


class VirtualClock:
    """A clock that only counts: sleep (or advance) moves it at once, so nothing ever waits."""

    virtual = True

    def __init__(self, t: float = 0.0):
        self.t = float(t)

    def monotonic(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(0.0, float(seconds))

    advance = sleep
