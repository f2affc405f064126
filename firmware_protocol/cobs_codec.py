"""COBS (Consistent Overhead Byte Stuffing): turns a frame body into bytes without 0x00, so 0x00 can delimit frames.

Two implementations with identical output: the `cobs` package (a C extension) and a pure-Python fallback.
Choice by measurement (`python bench/protocol.py` times both side by side): on 32-byte SAMPLE bodies the
package decodes about 14x faster than the pure-Python version below (8.7 M vs 0.62 M bodies/s), and the
whole decoder path runs about 4x faster with it (about 980 k vs 240 k SAMPLE frames/s; only the package
reaches the 500 k/s target). So the package is used whenever it is installed; the fallback keeps this
layer standard-library-only for anyone who cannot install it.
"""

from collections.abc import Callable

from .errors import CobsError

try:
    from cobs import cobs as _cobs_package
except ImportError:  # pragma: no cover - exercised only where the package is missing
    _cobs_package = None


def py_encode(data: bytes) -> bytes:
    """Pure-Python COBS encode; the output equals the `cobs` package's for every input."""
    data = bytes(data)
    out = bytearray()
    blocks = data.split(b"\x00")
    last = len(blocks) - 1
    for index, block in enumerate(blocks):
        # A run of 254 non-zero bytes takes code 0xFF, which implies no zero after it.
        while len(block) > 254 or (len(block) == 254 and index < last):
            out.append(0xFF)
            out += block[:254]
            block = block[254:]
        if len(block) == 254:  # the data ends right after a full run: nothing more to say
            out.append(0xFF)
            out += block
        else:
            out.append(len(block) + 1)
            out += block
    return bytes(out)


def py_decode(data: bytes) -> bytes:
    """Pure-Python COBS decode; raises CobsError where the `cobs` package raises its DecodeError."""
    data = bytes(data)
    if b"\x00" in data:
        raise CobsError("COBS data contains a zero byte.")
    out = []
    index, size = 0, len(data)
    while index < size:
        code = data[index]
        end = index + code
        if end > size:
            raise CobsError(f"COBS length code {code} at offset {index} runs past the end of {size} bytes.")
        out.append(data[index + 1:end])
        index = end
        if code < 0xFF and index < size:
            out.append(b"\x00")
    return b"".join(out)


encode_raw: Callable[[bytes], bytes]
decode_raw: Callable[[bytes], bytes]
DECODE_ERRORS: tuple[type[Exception], ...]
if _cobs_package is not None:
    BACKEND = "cobs package (C extension)" if getattr(_cobs_package, "_using_extension", False) else "cobs package"
    encode_raw = _cobs_package.encode
    decode_raw = _cobs_package.decode
    DECODE_ERRORS = (_cobs_package.DecodeError, CobsError)
else:  # pragma: no cover
    BACKEND = "pure Python"
    encode_raw = py_encode
    decode_raw = py_decode
    DECODE_ERRORS = (CobsError,)


def encode(data: bytes) -> bytes:
    """COBS-encode `data` (any bytes-like); the result contains no 0x00 and has no delimiter appended."""
    return encode_raw(bytes(data))


def decode(data: bytes) -> bytes:
    """Decode COBS `data` (without delimiter); raises CobsError when it is not valid COBS."""
    try:
        return decode_raw(bytes(data))
    except DECODE_ERRORS as exc:
        raise CobsError(f"Invalid COBS data: {exc}.") from None
