"""From IMU messages that repeat a slower compass value to samples with each compass value once, at its own time.

Autopilots send the magnetometer beside the IMU in one message, but update it slower: ArduPilot's compass field is
the average of the backend's readings over the last 100 ms, published by the 10 Hz scheduler task (Copter, Plane,
Rover and Sub call compass.read() from their 10 Hz update_batt_compass / update_compass tasks;
AP_Compass_Backend::drain_accumulated_samples), and RAW_IMU / SCALED_IMUn repeat the last one in every message
(GCS_MAVLINK::send_raw_imu, send_scaled_imu). PX4's SCALED_IMUn repeat the last sensor_mag the same way. Taking
every message's field as a new reading counts each value several times at the wrong times; this module takes a
value once, when it changes, and stamps it at the centre of its averaging window:

- the value was published at some T between the message before and the one that shows it (and at most one period
  before that message): T is taken as the middle of that interval;
- its window is the period before T, so its centre is T − period/2;
- the period is measured as the median interval between changes when the stream is faster than the compass (so
  changes come more than a message apart); otherwise it cannot be seen, and `default_period_s` (ArduPilot's
  100 ms) is used, never more than the interval between changes.

A new value equal to the last one in all three (integer) components is not seen as new; that loses one repeated
reading, never adds a wrong one. Samples are held back `hold_s` so a compass value can be placed between the IMU
samples around its stamp (accelerometer and gyroscope interpolated there), and leave in time order.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from devices.board import Sample

Vector = Sequence[float]


class CompassCadence:
    """Feed `imu(t, accel, gyro)` and `compass(t, field, key)` in arrival order (vehicle seconds); take `ready()`."""

    def __init__(self, default_period_s: float = 0.1, hold_s: float = 0.4, averaged: bool = True):
        self.default_period_s = float(default_period_s)
        self.averaged = averaged          # False: the value is a point reading, stamped when it was published
        self.hold_s = float(hold_s)
        self._imu: deque = deque()        # (t, accel, gyro) not yet released
        self._mag: deque = deque()        # (stamp, field) not yet released
        self._last_imu: tuple | None = None   # the last released IMU reading, to interpolate after it
        self._last_key = None
        self._last_msg_t: float | None = None
        self._changes: deque = deque(maxlen=64)     # message times at which a new value appeared
        self._gaps: deque = deque(maxlen=64)        # intervals between compass-carrying messages
        self._released_t = -math.inf
        self.t0: float | None = None
        self.repeats = 0                  # messages whose compass value was a repeat
        self.late = 0                     # values whose stamp fell before samples already released (dropped)

    # --- input ----------------------------------------------------------------------------------------------

    def imu(self, t: float, accel: Vector, gyro: Vector) -> None:
        if self.t0 is None:
            self.t0 = t
        if self._imu and t <= self._imu[-1][0]:
            return  # a repeated or reordered message
        self._imu.append((t, tuple(accel), tuple(gyro)))

    def compass(self, t: float, field: Vector, key=None) -> None:
        """A message at time t carrying the compass's current value (`key`: what identifies a repeat, the field's
        integer components as sent; the field itself when None)."""
        key = tuple(field) if key is None else key
        previous_t, self._last_msg_t = self._last_msg_t, t
        if previous_t is not None and t > previous_t:
            self._gaps.append(t - previous_t)
        if key == self._last_key:
            self.repeats += 1
            return
        self._last_key = key
        self._changes.append(t)
        period = self.period_s
        earliest = t - period if previous_t is None else max(previous_t, t - period)
        published = 0.5 * (earliest + t)
        stamp = published - 0.5 * period if self.averaged else published
        if stamp <= self._released_t or (self._mag and stamp <= self._mag[-1][0]):
            self.late += 1
            return
        self._mag.append((stamp, tuple(float(v) for v in field)))

    @property
    def period_s(self) -> float:
        """The compass's update period as seen so far (see the module text)."""
        message = float(np.median(self._gaps)) if self._gaps else math.inf
        if len(self._changes) >= 4:
            changes = float(np.median(np.diff(np.asarray(self._changes))))
            if changes > 1.5 * message:
                return changes
            return min(self.default_period_s, changes)
        return self.default_period_s

    # --- output ---------------------------------------------------------------------------------------------

    def ready(self, flush: bool = False) -> list[Sample]:
        """Samples older than hold_s behind the newest IMU reading (all of them when `flush`), in time order."""
        if not self._imu:
            return []
        horizon = math.inf if flush else self._imu[-1][0] - self.hold_s
        out: list[Sample] = []
        while True:
            next_imu = self._imu[0][0] if self._imu else math.inf
            next_mag = self._mag[0][0] if self._mag else math.inf
            if min(next_imu, next_mag) > horizon or (not self._imu and not self._mag):
                break
            if abs(next_mag - next_imu) < 1e-6:  # the value falls on an IMU reading: it goes with it
                _, field = self._mag.popleft()
                t, accel, gyro = self._imu.popleft()
                self._last_imu = (t, accel, gyro)
                self._released_t = t
                out.append(Sample(t - self._origin(), accel, gyro, field))
            elif next_mag < next_imu:
                stamp, field = self._mag.popleft()
                sample = self._at(stamp, field)
                if sample is not None:
                    out.append(sample)
            else:
                t, accel, gyro = self._imu.popleft()
                self._last_imu = (t, accel, gyro)
                self._released_t = t
                out.append(Sample(t - self._origin(), accel, gyro, None))
        return out

    def _origin(self) -> float:
        return 0.0 if self.t0 is None else self.t0

    def _at(self, stamp: float, field) -> Sample | None:
        """A sample at `stamp` carrying the compass value, with the IMU interpolated between its neighbours."""
        before, after = self._last_imu, self._imu[0] if self._imu else None
        if before is None and after is None:
            return None
        if before is None:
            self.late += 1
            return None  # before the first IMU reading: no attitude to put beside it
        if after is None or after[0] <= before[0]:
            accel, gyro = before[1], before[2]
        else:
            w = (stamp - before[0]) / (after[0] - before[0])
            accel = tuple((1 - w) * a + w * b for a, b in zip(before[1], after[1]))
            gyro = tuple((1 - w) * a + w * b for a, b in zip(before[2], after[2]))
        self._released_t = stamp
        return Sample(stamp - self._origin(), tuple(accel), tuple(gyro), field)
