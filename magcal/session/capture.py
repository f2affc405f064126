"""The current attempt's samples as the session machine receives them: in strictly increasing time (the fits need
it), in chunks of a tenth of a second of board time, and as a Recording for the fit."""

from __future__ import annotations

import math

import numpy as np

from magcal.recording import Recording

CHUNK_S = 0.1  # big batches (a fast replay) are handled in slices of this much board time


class Capture:
    """The current attempt's samples, in strictly increasing time (the fits need it), handed over in chunks."""

    def __init__(self):
        self.samples: list = []
        self.skipped = 0             # samples whose time did not increase, over the whole session
        self.last_t = -math.inf
        self.level_end: int | None = None   # where the tilted circle's samples begin, once it is asked for

    def new_attempt(self) -> None:
        self.samples = []
        self.level_end = None

    def chunks(self, samples):
        """The new samples in slices of CHUNK_S board time; those whose time does not increase are skipped."""
        chunk = []
        for s in samples:
            if s.t <= self.last_t:
                self.skipped += 1
                continue
            self.last_t = s.t
            chunk.append(s)
            if chunk[-1].t - chunk[0].t >= CHUNK_S:
                yield chunk
                chunk = []
        if chunk:
            yield chunk

    def recording(self, attempt: int) -> Recording:
        """The attempt's samples as a magcal Recording (mag NaN on rows without a reading)."""
        n = len(self.samples)
        mag = np.full((n, 3), np.nan)
        for i, s in enumerate(self.samples):
            if s.mag is not None:
                mag[i] = s.mag
        return Recording(
            t=np.array([s.t for s in self.samples], dtype=float),
            accel=np.array([s.accel for s in self.samples], dtype=float).reshape(n, 3),
            gyro=np.array([s.gyro for s in self.samples], dtype=float).reshape(n, 3),
            mag=mag, metadata={"attempt": str(attempt)}, source=f"session attempt {attempt}",
        )
