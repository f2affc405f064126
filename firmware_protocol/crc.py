"""The two CRCs of the protocol, both computed by C code in the standard library (no hand-written tables).

CRC-16/IBM-3740 (a.k.a. CRC-16/CCITT-FALSE) protects frames; CRC-32/ISO-HDLC (the zlib one) protects the
calibration record and the storage slots.
"""

import binascii
import zlib

# Check values: the CRC of the ASCII bytes "123456789", as listed in the catalogue of CRC parameters.
CHECK_INPUT = b"123456789"
CRC16_CHECK = 0x29B1
CRC32_CHECK = 0xCBF43926


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/IBM-3740: poly 0x1021, init 0xFFFF, not reflected, xorout 0. `crc` continues a running CRC."""
    return binascii.crc_hqx(data, crc)


def crc32(data: bytes, crc: int = 0) -> int:
    """CRC-32/ISO-HDLC: poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF. `crc` continues a running CRC."""
    return zlib.crc32(data, crc)
