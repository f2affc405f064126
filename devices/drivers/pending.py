"""What every streaming driver's read_samples does: wait for pumped items, and report a lost link only after
handing out what arrived before it."""

from __future__ import annotations

import time
from collections.abc import Callable

from devices.errors import DeviceDisconnected


class PendingReader:
    """Mixin: the driver's `_pump(timeout)` appends to `self._pending` and may raise DeviceDisconnected."""

    _pending: list
    _deferred_error: DeviceDisconnected | None = None
    _pump: Callable[[float], object]  # the driver's: read once, waiting up to the timeout in seconds

    def _take_pending(self, timeout: float) -> list:
        """Everything pumped so far, waiting up to `timeout` s for the first item; [] when none came."""
        if self._deferred_error is not None and not self._pending:
            error, self._deferred_error = self._deferred_error, None
            raise error
        deadline = time.monotonic() + timeout
        if self._pending and self._deferred_error is None:
            try:
                self._pump(0.0)
            except DeviceDisconnected as exc:  # hand out what came before the link went, then report it
                self._deferred_error = exc
        while not self._pending:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return []
            self._pump(remaining)
        taken, self._pending = self._pending, []
        return taken
