"""In-memory transport to a board that lives in this process (the `sim://` board, fakes in tests).

The board side is any object with `receive(data: bytes)` (bytes from the host) and `transmit(timeout) -> bytes`
(bytes for the host; may wait up to `timeout`, or advance virtual time). Nothing is shortcut: the driver on top
still encodes and decodes every frame.
"""

from __future__ import annotations

from typing import Protocol

from devices.transports import Transport


class Endpoint(Protocol):
    """The board side of a MemoryTransport."""

    def receive(self, data: bytes) -> None: ...

    def transmit(self, timeout: float) -> bytes: ...


class MemoryTransport(Transport):
    kind = "memory"

    def __init__(self, endpoint: Endpoint, name: str = "in-memory board"):
        super().__init__()
        self.endpoint = endpoint
        self.name = name

    def _read(self, timeout: float) -> bytes:
        data = self.endpoint.transmit(timeout)
        if data:
            self._tap("in", data)
        return data

    def _write(self, data: bytes) -> None:
        self._tap("out", data)
        self.endpoint.receive(data)

    def _close(self) -> None:
        pass  # nothing to release: the endpoint lives on
