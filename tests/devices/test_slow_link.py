"""Reply timeouts on a slow link: a request and its reply take time on the wire, at the link's byte rate, and the
client waits for that on top of the board's own answer time (3 ms per byte: a 99-byte SET_CAL alone takes 0.3 s,
more than the 0.2 s a board is given to answer)."""

import time

import pytest

from firmware_protocol import messages as m
from firmware_protocol.framing import FrameDecoder
from firmware_protocol.record import CalibrationRecord

from devices.drivers.framer import StreamFramer
from devices.drivers.protocol_client import ProtocolClient
from devices.errors import DeviceTimeout
from devices.transports import Transport

BYTE_S = 0.003


class SlowWire(Transport):
    """A link that carries `byte_time_s` seconds per byte both ways (in wall time), to a board that answers every
    request with an ACK `think_s` after the request's last byte arrived."""

    kind = "memory"

    def __init__(self, byte_time_s=BYTE_S, declared=True, think_s=0.005):
        super().__init__()
        self.name = "slow link"
        self.byte_time_s = byte_time_s if declared else 0.0
        self.per_byte = byte_time_s
        self.think_s = think_s
        self.decoder = FrameDecoder()
        self.free_at = 0.0         # when the wire towards the host is free again
        self.to_host = []          # (arrival time, byte)

    def _write(self, data):
        start = time.monotonic()
        arrived = start + len(data) * self.per_byte   # the board has the whole request then
        for frame in self.decoder.feed(data):
            request = m.decode_message(frame)
            reply = m.encode_message(m.Ack(frame.seq, request.TYPE), 0)
            t = max(arrived + self.think_s, self.free_at)
            for i, byte in enumerate(reply):
                self.to_host.append((t + (i + 1) * self.per_byte, byte))
            self.free_at = t + len(reply) * self.per_byte

    def _read(self, timeout):
        deadline = time.monotonic() + timeout
        while True:
            now = time.monotonic()
            ready = [b for t, b in self.to_host if t <= now]
            if ready:
                self.to_host = self.to_host[len(ready):]
                return bytes(ready)
            if now >= deadline:
                return b""
            time.sleep(min(0.002, max(0.0, deadline - now)))

    def _close(self):
        pass


def test_a_calibration_write_on_a_3_ms_per_byte_link_does_not_time_out():
    client = ProtocolClient(StreamFramer(SlowWire()), timeout=0.2, retries=0)
    started = time.monotonic()
    reply = client.request(m.SetCal(CalibrationRecord()))
    assert isinstance(reply, m.Ack)
    assert time.monotonic() - started > 99 * BYTE_S   # it really took the request's time on the wire
    assert client.reply_timeout(0.2, 99) == pytest.approx(0.2 + (99 + 252) * BYTE_S)


def test_without_the_link_rate_the_same_write_times_out():
    """The reason for the rule: the fixed 0.2 s is shorter than the request's own time on this wire."""
    client = ProtocolClient(StreamFramer(SlowWire(declared=False)), timeout=0.2, retries=0)
    with pytest.raises(DeviceTimeout, match="did not answer SETCAL"):
        client.request(m.SetCal(CalibrationRecord()))


def test_a_serial_port_declares_ten_bits_per_byte_at_its_baud_rate():
    from devices.transports.serial import SerialTransport

    class Port:
        baudrate = 3333
        port = "/dev/ttyUSB9"

    assert SerialTransport(Port()).byte_time_s == pytest.approx(10 / 3333)
