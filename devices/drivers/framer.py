"""The framer: protocol messages to wire frames and back, over one byte transport.

It owns the COBS frame stream (firmware_protocol.framing) and nothing above it: no sequence numbers of its own, no
retries, no idea which frame answers which request. A USB-HID board carries the very same frame stream inside
64-byte reports; the HID transport takes the reports apart (firmware_protocol.hid's reassembler), so this one framer
serves serial, HID and in-memory boards alike.
"""

from __future__ import annotations

from firmware_protocol import messages as m
from firmware_protocol.framing import Frame, FrameDecoder
from firmware_protocol.samples import SampleBlock, split_samples

from devices.transports import Transport


class StreamFramer:
    """COBS frames on a byte transport: `send(msg, seq)` writes one frame, `receive(timeout)` reads what came."""

    def __init__(self, transport: Transport):
        self.transport = transport
        self.decoder = FrameDecoder()

    @property
    def name(self) -> str:
        return self.transport.name

    def send(self, msg: m.Message, seq: int) -> int:
        """Write `msg` as one frame with sequence number `seq`; the number of bytes it took on the wire."""
        frame = m.encode_message(msg, seq)
        self.transport.write(frame)
        return len(frame)

    def receive(self, timeout: float) -> tuple[SampleBlock, list[Frame]] | None:
        """Read once, waiting up to `timeout` s: (the SAMPLE frames as one block, every other frame in order), or
        None when no bytes came. Raises what the transport raises (DeviceDisconnected)."""
        data = self.transport.read(timeout)
        if not data:
            return None
        # Samples stay in bulk (a SampleBlock per read) from the decoder to numpy: no object per sample.
        return split_samples(self.decoder.feed_bodies(data))

    def counters(self) -> dict[str, int]:
        """The decoder's link counters (frames, CRC and framing errors, oversize chunks, sequence gaps)."""
        return self.decoder.counters()

    def close(self) -> None:
        self.transport.close()
