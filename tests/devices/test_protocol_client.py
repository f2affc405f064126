"""The protocol client on its own: sequence numbers, retries, reply checks and the frames nobody asked for."""

import pytest

from firmware_protocol import messages as m
from firmware_protocol.errors import ErrorCode
from firmware_protocol.framing import FrameDecoder, encode_frame
from firmware_protocol.record import CalibrationRecord

from devices.drivers.framer import StreamFramer
from devices.drivers.protocol import ProtocolBoard
from devices.drivers.protocol_client import HINTS, ProtocolClient
from devices.errors import BoardRejected, DeviceError, DeviceTimeout
from devices.transports.memory import MemoryTransport


class Endpoint:
    """A board that answers each request frame through `answer(endpoint, frame) -> [(type, payload), ...]`."""

    def __init__(self, answer):
        self.answer = answer
        self.decoder = FrameDecoder()
        self.out = b""
        self.seen = []
        self.tx = 0

    def receive(self, data):
        for frame in self.decoder.feed(data):
            self.seen.append(frame)
            for msg_type, payload in self.answer(self, frame):
                self.out += encode_frame(msg_type, self.tx, payload)
                self.tx = (self.tx + 1) & 0xFF

    def transmit(self, timeout):
        data, self.out = self.out, b""
        return data


def client_for(answer, **options):
    endpoint = Endpoint(answer)
    framer = StreamFramer(MemoryTransport(endpoint, "scripted board"))
    return ProtocolClient(framer, timeout=0.01, **options), endpoint


RECORD = CalibrationRecord.unpack(CalibrationRecord(  # through binary32 once, as every board stores it
    method=4, hard_iron_uT=(4.7, -3.3, 7.6), field_uT=48.0, dip_deg=62.0, timestamp=1_700_000_000).pack())


def identity(version=1):
    return m.Identity(version, 2, 0, 1, m.Capability.CAN_STREAM, m.Sensor(7), 100, 100, 100, 0.001, 0.001, 0.1,
                      b"ABCDEFGH", "scripted")


def sample(n):
    return m.Sample(n * 10_000, n, 0, (1, 2, 3), (4, 5, 6), (7, 8, 9))


def test_every_try_is_a_new_frame_and_the_ack_of_the_last_one_counts():
    def answer(ep, frame):
        if frame.seq < 2:
            return []  # the first two tries are lost
        return [(m.Ack.TYPE, m.Ack(frame.seq - 1, frame.type).pack()),  # a late answer to an earlier try
                (m.Ack.TYPE, m.Ack(frame.seq, frame.type).pack())]

    client, endpoint = client_for(answer)
    assert client.request(m.Commit()) == m.Ack(2, m.Commit.TYPE)
    assert [(f.type, f.seq) for f in endpoint.seen] == [(m.Commit.TYPE, 0), (m.Commit.TYPE, 1), (m.Commit.TYPE, 2)]
    assert client.request(m.Revert()) == m.Ack(3, m.Revert.TYPE)  # the sequence number goes on counting


def test_sequence_numbers_wrap_at_256():
    client, endpoint = client_for(lambda ep, frame: [(m.Ack.TYPE, m.Ack(frame.seq, frame.type).pack())])
    for _ in range(258):
        client.request(m.Revert())
    assert [f.seq for f in endpoint.seen[-3:]] == [255, 0, 1]


def test_silence_after_every_try_is_a_timeout_naming_the_request():
    client, endpoint = client_for(lambda ep, frame: [], retries=1)
    with pytest.raises(DeviceTimeout, match=r"scripted board did not answer GETCAL after 2 tries \(10 ms each\)"):
        client.request(m.GetCal(m.CalWhich.STORED))
    assert len(endpoint.seen) == 2


def test_a_nak_becomes_board_rejected_with_its_hint_and_the_board_name():
    client, _ = client_for(lambda ep, frame: [(m.Nak.TYPE, m.Nak(frame.seq, frame.type, ErrorCode.BUSY).pack())])
    client.board_name = "bench board"
    with pytest.raises(BoardRejected) as info:
        client.request(m.Commit())
    assert str(info.value) == f"bench board refused COMMIT (BUSY): {HINTS[ErrorCode.BUSY]}."
    assert info.value.code == "BUSY"


def test_a_nak_code_from_a_newer_firmware_keeps_its_number():
    client, _ = client_for(lambda ep, frame: [(m.Nak.TYPE, m.Nak(frame.seq, frame.type, 77).pack())])
    with pytest.raises(BoardRejected, match=r"refused REVERT \(error 77\): the firmware gave an error code") as info:
        client.request(m.Revert())
    assert info.value.code == "error 77"


def test_a_reply_of_the_wrong_kind_is_refused():
    client, _ = client_for(lambda ep, frame: [(m.Ack.TYPE, m.Ack(frame.seq, frame.type).pack())])
    with pytest.raises(DeviceError, match="answered GETCAL with Ack\\.$"):
        client.request(m.GetCal())


def test_an_ack_for_another_request_type_is_refused():
    client, _ = client_for(lambda ep, frame: [(m.Ack.TYPE, m.Ack(frame.seq, m.Revert.TYPE).pack())])
    with pytest.raises(DeviceError, match="answered COMMIT with Ack for REVERT"):
        client.request(m.Commit())


def test_identity_answers_only_identify():
    identity = m.Identity(1, 1, 0, 0, m.Capability.CAN_STREAM, m.Sensor(7), 100, 100, 100, 0.5, 0.25, 0.125,
                          b"ABCDEFGH", "who")  # scales exact in binary32

    def answer(ep, frame):
        replies = [(m.Identity.TYPE, identity.pack())]  # an IDENTITY before every reply: only IDENTIFY takes it
        if frame.type != m.Identify.TYPE:
            replies.append((m.Ack.TYPE, m.Ack(frame.seq, frame.type).pack()))
        return replies

    client, _ = client_for(answer)
    assert client.request(m.StreamStop()) == m.Ack(0, m.StreamStop.TYPE)
    assert client.request(m.Identify()) == identity


def test_samples_and_logs_that_arrive_during_a_request_are_handed_on():
    def answer(ep, frame):
        return [(m.Sample.TYPE, sample(0).pack()), (m.Log.TYPE, m.Log(m.LogLevel.WARN, "hot").pack()),
                (m.Sample.TYPE, sample(1).pack()), (m.Ack.TYPE, m.Ack(frame.seq, frame.type).pack())]

    blocks = []
    client, _ = client_for(answer, on_samples=blocks.append)
    client.request(m.StreamStart(100))
    assert [b.sample(i) for b in blocks for i in range(len(b))] == [sample(0), sample(1)]
    assert list(client.logs) == [(int(m.LogLevel.WARN), "hot")]


def test_the_board_keeps_samples_that_came_with_a_reply_for_the_next_read():
    identity = m.Identity(1, 1, 0, 0, m.Capability.CAN_STREAM, m.Sensor(7), 100, 100, 100, 0.5, 0.25, 0.1,
                          b"ABCDEFGH", "keeper")

    sent = []

    def answer(ep, frame):
        if frame.type == m.Identify.TYPE:
            return [(m.Identity.TYPE, identity.pack())]
        start = len(sent)
        sent.extend(range(start, start + 3))
        return [(m.Ack.TYPE, m.Ack(frame.seq, frame.type).pack())] + [
            (m.Sample.TYPE, sample(n).pack()) for n in range(start, start + 3)]

    board = ProtocolBoard(MemoryTransport(Endpoint(answer), "keeper"), request_timeout=0.01)
    board.start_stream()
    board.set_calibration(CalibrationRecord.identity())  # three more samples come with this ACK
    got = board.read_samples(timeout=0.0)
    assert [s.t for s in got] == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04, 0.05])
    assert got[0].accel == (0.5, 1.0, 1.5) and got[0].gyro == (1.0, 1.25, 1.5)
    assert board.dropped_samples == 0 and board.client.board_name == "keeper"


# --- the same through ProtocolBoard ---------------------------------------------------------------------------


def test_silence_times_out_after_three_retries():
    endpoint = Endpoint(lambda ep, frame: [])
    with pytest.raises(DeviceTimeout, match="did not answer IDENTIFY after 4 tries"):
        ProtocolBoard(MemoryTransport(endpoint, "quiet"), request_timeout=0.01)
    assert [f.seq for f in endpoint.seen] == [0, 1, 2, 3]  # each retry is a new frame


def test_a_lost_request_is_retried_and_a_stale_reply_ignored():
    def answer(ep, frame):
        if frame.type == m.Identify.TYPE:
            return [(m.Identity.TYPE, identity().pack())]
        if len(ep.seen) == 2:
            return []  # first GET_CAL lost
        if len(ep.seen) == 3:  # answer the retry, after a stale reply to an old sequence number
            ep.out += encode_frame(m.Ack.TYPE, 99, m.Ack(200, frame.type).pack())
        return [(m.Cal.TYPE, m.Cal(frame.seq, m.CalWhich.ACTIVE, RECORD).pack())]

    board = ProtocolBoard(MemoryTransport(Endpoint(answer), "flaky"), request_timeout=0.01)
    assert board.info.name == "scripted"
    assert board.get_calibration() == RECORD


def test_a_board_of_another_protocol_version_is_refused():
    endpoint = Endpoint(lambda ep, frame: [(m.Identity.TYPE, identity(version=2).pack())])
    with pytest.raises(DeviceError, match="speaks magcal protocol version 2"):
        ProtocolBoard(MemoryTransport(endpoint, "future"))
