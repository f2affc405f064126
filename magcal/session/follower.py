"""The live attitude of a streaming board: the incremental AttitudeEKF stepped sample by sample, with the turn
rate over a short window and the tilt from level. One loop for the session's turn and its verify step."""

from __future__ import annotations

import math
from collections import deque

from magcal.ekf import AttitudeEKF, FilterSettings
from magcal.session.stillness import StillFigures

MIN_STEP_S = 1e-4  # a repeated timestamp still moves the filter on, by this much


class AttitudeFollower:
    """Feed samples in time order; roll, pitch (rad), yaw_deg (continuous, 0 at the first sample), rate_dps and
    tilt_deg follow the latest one."""

    def __init__(self, still: StillFigures, t0: float, rate_window_s: float = 0.5):
        self.ekf = AttitudeEKF(gyro_bias=still.gyro_bias, initial_accel=still.accel_mean,
                               settings=FilterSettings(gravity=still.gravity))
        self.rate_window_s = rate_window_s
        self.t = t0
        self.roll = self.pitch = 0.0
        self.yaw = 0.0          # rad
        self.yaw_deg = 0.0
        self.rate_dps = 0.0
        self.tilt_deg = 0.0
        self._recent = deque([(t0, 0.0)])   # (t, yaw_deg) over the last rate_window_s

    def step(self, sample) -> None:
        self.roll, self.pitch, self.yaw = self.ekf.update(max(sample.t - self.t, MIN_STEP_S), sample.gyro,
                                                          sample.accel)
        self.t = sample.t
        self.yaw_deg = math.degrees(self.yaw)
        recent = self._recent
        recent.append((sample.t, self.yaw_deg))
        while len(recent) > 2 and recent[1][0] <= sample.t - self.rate_window_s:
            recent.popleft()
        span = sample.t - recent[0][0]
        self.rate_dps = abs(self.yaw_deg - recent[0][1]) / span if span > 0 else 0.0
        cos_tilt = math.cos(self.roll) * math.cos(self.pitch)
        self.tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt))))
