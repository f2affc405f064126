import pytest
from cobs import cobs as cobs_package
from hypothesis import given
from hypothesis import strategies as st

from firmware_protocol import cobs_codec
from firmware_protocol.crc import CHECK_INPUT, CRC16_CHECK, CRC32_CHECK, crc16, crc32
from firmware_protocol.errors import CobsError, ProtocolError


def test_crc_check_values():
    assert crc16(CHECK_INPUT) == CRC16_CHECK == 0x29B1
    assert crc32(CHECK_INPUT) == CRC32_CHECK == 0xCBF43926


def test_crcs_continue_across_spans():
    assert crc16(b"6789", crc16(b"12345")) == 0x29B1
    assert crc32(b"6789", crc32(b"12345")) == 0xCBF43926


def test_cobs_known_encodings():
    # Examples in the style of the COBS paper: each 0x00 becomes the distance to the next one.
    assert cobs_codec.encode(b"") == b"\x01"
    assert cobs_codec.encode(b"\x00") == b"\x01\x01"
    assert cobs_codec.encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert cobs_codec.encode(b"\x11\x00\x00\x00") == b"\x02\x11\x01\x01\x01"
    assert cobs_codec.encode(bytes(range(1, 255))) == b"\xff" + bytes(range(1, 255))


@pytest.mark.parametrize("bad", [b"\x05\x01", b"\x02", b"\x01\x00\x01", b"\x03a"])
def test_cobs_invalid_input_raises_protocol_error(bad):
    assert issubclass(CobsError, ProtocolError)
    with pytest.raises(CobsError, match="Invalid COBS data"):
        cobs_codec.decode(bad)
    with pytest.raises(CobsError):
        cobs_codec.py_decode(bad)


@given(st.binary(max_size=800))
def test_pure_python_cobs_equals_package(data):
    encoded = cobs_package.encode(data)
    assert cobs_codec.py_encode(data) == encoded
    assert b"\x00" not in encoded
    assert cobs_codec.py_decode(encoded) == data


@given(st.binary(min_size=1, max_size=300).filter(lambda b: b"\x00" not in b))
def test_pure_python_decode_agrees_on_arbitrary_chunks(chunk):
    try:
        expected = cobs_package.decode(chunk)
    except cobs_package.DecodeError:
        expected = None
    try:
        got = cobs_codec.py_decode(chunk)
    except CobsError:
        got = None
    assert got == expected
