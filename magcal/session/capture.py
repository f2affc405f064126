"""The current attempt's samples as the session machine receives them: in strictly increasing time (the fits need
it), in chunks of a tenth of a second of board time, and as a Recording for the fit.

The Recording holds the samples as the session recording stores them (magcal.recording.RecordingWriter: ten
significant digits of time, seven of every sensor value), and `parts` says for each sample of a batch which part
of the fit it went into, so that `magcal fit` on the session recording fits exactly what the session fitted."""

from __future__ import annotations

import math

import numpy as np

from magcal.recording import Recording

CHUNK_S = 0.1  # big batches (a fast replay) are handled in slices of this much board time
LEVEL, TILTED = 1, 2  # the recording's fit_part codes (magcal.fit.preparation reads them)


def as_recorded(values, digits: int = 7) -> np.ndarray:
    """The values as the recording's CSV keeps them (RecordingWriter's format: `digits` significant digits)."""
    flat = np.asarray(values, dtype=float).ravel()
    return np.array([float(f"{v:.{digits}g}") for v in flat]).reshape(np.shape(values))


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
        """The attempt's samples as a magcal Recording (mag NaN on rows without a reading), as recorded."""
        n = len(self.samples)
        mag = np.full((n, 3), np.nan)
        for i, s in enumerate(self.samples):
            if s.mag is not None:
                mag[i] = s.mag
        return Recording(
            t=as_recorded([s.t for s in self.samples], digits=10),
            accel=as_recorded(np.array([s.accel for s in self.samples], dtype=float).reshape(n, 3)),
            gyro=as_recorded(np.array([s.gyro for s in self.samples], dtype=float).reshape(n, 3)),
            mag=as_recorded(mag), metadata={"attempt": str(attempt)}, source=f"session attempt {attempt}",
        )

    def parts(self, batch) -> list[int]:
        """For each sample of a batch just fed: LEVEL or TILTED (the part of this attempt's fit it belongs to, by
        `level_end`), or 0 when the attempt did not take it (a time that did not increase, a sample after the fit,
        or one of an attempt given up in the same batch)."""
        tail = self.samples[-len(batch):] if batch else []
        start = len(self.samples) - len(tail)
        index = {id(s): start + i for i, s in enumerate(tail)}
        out = []
        for s in batch:
            i = index.get(id(s))
            out.append(0 if i is None else TILTED if self.level_end is not None and i >= self.level_end else LEVEL)
        return out
