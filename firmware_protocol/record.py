"""The 92-byte calibration record: what SET_CAL sends, CAL returns and the storage slots hold."""

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NoReturn

from .crc import crc32
from .errors import ErrorCode, ProtocolError

RECORD_SIZE = 92
RECORD_FORMAT_VERSION = 1
_BODY = struct.Struct("<BBH3f9f5ffffI")  # bytes 0..87; the CRC-32 follows
assert _BODY.size == RECORD_SIZE - 4
_F32X9 = struct.Struct("<9f")

METHOD_IDS = {
    "identity": 0,
    "conventional": 1,
    "linear": 2,
    "sinusoidal": 3,
    "ellipsoid": 4,
    "joint": 5,
    "auto": 6,
    "external": 255,
}

# Physical bounds (SPEC.md §9 "Checks"): a board refuses a record outside them with OUT_OF_RANGE, and the host
# applies the same numbers before it fits, exports or writes anything. This is their one Python home.
# Soft-iron diagonal/off-diagonal and field follow ArduPilot's compass calibrator (libraries/AP_Compass,
# CompassCalibrator.cpp fit_acceptable: diagonals 0.2..5, off-diagonals below 1, field radius
# FIELD_RADIUS_MIN..MAX = 150..950 mGauss). The hard-iron limit is above ArduPilot's COMPASS_OFFS_MAX (1800 mGauss
# per axis, for a compass kept away from magnets on a drone): a phone's compass sits beside its speaker magnet and
# reads real offsets of up to about 550 µT (an iPhone 4S in the Inria attitude benchmark), SPEC.md §9.
HARD_IRON_MAX_UT = 600.0  # per axis, inclusive
SOFT_IRON_DIAGONAL = (0.2, 5.0)
SOFT_IRON_OFF_DIAGONAL_MAX = 1.0  # exclusive
SOFT_IRON_CONDITION_MAX = 15.0  # Frobenius condition number; admits every matrix whose 2-norm one is <= 10
DEVIATION_MAX_DEG = 45.0
FIELD_UNKNOWN_UT = 0.0  # "not measured" (the identity record); any other field must lie in FIELD_RANGE_UT
FIELD_RANGE_UT = (15.0, 95.0)
DIP_RANGE_DEG = (-90.0, 90.0)

_IDENTITY_3X3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def _soft_iron_terms(soft_iron: Sequence[float]) -> tuple[float, float, float]:
    """(det S, |S|_F^2, |adj S|_F^2) of a row-major 3x3, in the C library's order of operations."""
    a, b, c, d, e, f, g, h, i = (float(v) for v in soft_iron)
    cofactors = (e * i - f * h, f * g - d * i, d * h - e * g,
                 c * h - b * i, a * i - c * g, b * g - a * h,
                 b * f - c * e, c * d - a * f, a * e - b * d)
    det = a * cofactors[0] + b * cofactors[1] + c * cofactors[2]
    norm2 = a * a + b * b + c * c + d * d + e * e + f * f + g * g + h * h + i * i
    return det, norm2, sum(x * x for x in cofactors)


def soft_iron_condition(soft_iron: Sequence[float]) -> float:
    """Frobenius condition number |S|_F * |S^-1|_F of a row-major 3x3 (3.0 for the identity; inf when singular).

    Always >= the 2-norm condition number (largest over smallest singular value) and at most 3x it. Computed
    as |S|_F * |adj S|_F / |det S| with arithmetic only, because a board without libm must get the same
    answer (numpy.linalg.cond(S, "fro") agrees to rounding).
    """
    det, norm2, adj2 = _soft_iron_terms(soft_iron)
    return math.inf if det == 0.0 else math.sqrt(norm2 * adj2) / abs(det)


def soft_iron_acceptable(soft_iron: Sequence[float]) -> bool:
    """True when det S > 0 and the Frobenius condition number is <= SOFT_IRON_CONDITION_MAX.

    Compared squared, exactly as the C library does it, so host and board agree on every binary32 matrix.
    """
    det, norm2, adj2 = _soft_iron_terms(soft_iron)
    return det > 0.0 and norm2 * adj2 <= SOFT_IRON_CONDITION_MAX * SOFT_IRON_CONDITION_MAX * det * det


class RecordError(ProtocolError):
    """A record that a board must refuse; `code` is "bad_length", "bad_crc" or "out_of_range"."""

    _ERROR_CODES = {
        "bad_length": ErrorCode.BAD_LENGTH,
        "bad_crc": ErrorCode.BAD_CRC,
        "out_of_range": ErrorCode.OUT_OF_RANGE,
    }

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.error_code = self._ERROR_CODES[code]


@dataclass(frozen=True)
class CalibrationRecord:
    """A magnetometer calibration as the board stores it (units in the field names; body frame FRD).

    corrected = soft_iron @ (raw - hard_iron); heading_corr = h - (A + B sin h + C cos h + D sin 2h + E cos 2h).
    Floats are stored as binary32, so values read back are the nearest binary32 to what was packed.
    """

    method: int = 0
    hard_iron_uT: tuple[float, ...] = (0.0, 0.0, 0.0)
    soft_iron: tuple[float, ...] = _IDENTITY_3X3  # row-major 3x3
    deviation_deg: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)  # A, B, C, D, E
    field_uT: float = 0.0
    dip_deg: float = 0.0
    quality_deg: float = 0.0
    timestamp: int = 0  # Unix seconds, UTC
    flags: int = 0
    format_version: int = RECORD_FORMAT_VERSION

    def __post_init__(self) -> None:
        # Accept lists or arrays for the vector fields, but store tuples so records compare and hash cleanly.
        for name in ("hard_iron_uT", "soft_iron", "deviation_deg"):
            object.__setattr__(self, name, tuple(getattr(self, name)))

    @classmethod
    def identity(cls) -> "CalibrationRecord":
        """The record in force when nothing is stored: no correction at all."""
        return cls()

    def pack(self) -> bytes:
        """The 92 wire bytes, CRC-32 included. Does not range-check (call validate() for that)."""
        hard, soft, dev = tuple(self.hard_iron_uT), tuple(self.soft_iron), tuple(self.deviation_deg)
        if (len(hard), len(soft), len(dev)) != (3, 9, 5):
            raise RecordError(
                "out_of_range",
                f"Calibration record needs 3 hard-iron, 9 soft-iron and 5 deviation values, "
                f"got {len(hard)}, {len(soft)} and {len(dev)}.",
            )
        try:
            body = _BODY.pack(self.format_version, self.method, self.flags, *hard, *soft, *dev,
                              self.field_uT, self.dip_deg, self.quality_deg, self.timestamp)
        except (struct.error, OverflowError, TypeError) as exc:
            raise RecordError("out_of_range", f"Calibration record field does not fit its wire type: {exc}.") from None
        return body + crc32(body).to_bytes(4, "little")

    @classmethod
    def unpack(cls, data: bytes, validate: bool = True) -> "CalibrationRecord":
        """Parse 92 bytes. Checks length, then CRC, then (when `validate`) the ranges; raises RecordError."""
        data = bytes(data)
        if len(data) != RECORD_SIZE:
            raise RecordError("bad_length", f"Calibration record is {len(data)} bytes; it must be {RECORD_SIZE}.")
        stored = int.from_bytes(data[88:92], "little")
        computed = crc32(data[:88])
        if stored != computed:
            raise RecordError("bad_crc",
                              f"Calibration record CRC-32 is 0x{stored:08X}; its bytes give 0x{computed:08X}.")
        v = _BODY.unpack(data[:88])
        record = cls(format_version=v[0], method=v[1], flags=v[2], hard_iron_uT=v[3:6], soft_iron=v[6:15],
                     deviation_deg=v[15:20], field_uT=v[20], dip_deg=v[21], quality_deg=v[22], timestamp=v[23])
        if validate:
            record.validate()
        return record

    def validate(self) -> "CalibrationRecord":
        """Raise RecordError("out_of_range", ...) naming the first field a board would refuse."""
        def refuse(problem: str) -> NoReturn:
            raise RecordError("out_of_range", f"Calibration record refused: {problem}.")

        if self.format_version != RECORD_FORMAT_VERSION:
            refuse(f"format version {self.format_version} (this protocol knows only {RECORD_FORMAT_VERSION})")
        floats = {
            "hard_iron_uT": self.hard_iron_uT, "soft_iron": self.soft_iron, "deviation_deg": self.deviation_deg,
            "field_uT": (self.field_uT,), "dip_deg": (self.dip_deg,), "quality_deg": (self.quality_deg,),
        }
        for name, values in floats.items():
            for value in values:
                if not math.isfinite(value):
                    refuse(f"{name} holds {value}, not a finite number")
        for value in self.hard_iron_uT:
            if abs(value) > HARD_IRON_MAX_UT:
                refuse(f"hard-iron component {value} µT exceeds ±{HARD_IRON_MAX_UT:g} µT")
        low, high = SOFT_IRON_DIAGONAL
        for index, value in enumerate(self.soft_iron):
            if index % 4 == 0:
                if not low <= value <= high:
                    refuse(f"soft-iron diagonal {value} is outside [{low:g}, {high:g}]")
            elif abs(value) >= SOFT_IRON_OFF_DIAGONAL_MAX:
                refuse(f"soft-iron off-diagonal {value} has magnitude >= {SOFT_IRON_OFF_DIAGONAL_MAX:g}")
        soft32 = _F32X9.unpack(_F32X9.pack(*self.soft_iron))  # the board judges the binary32 values it receives
        if not soft_iron_acceptable(soft32):
            if _soft_iron_terms(soft32)[0] <= 0.0:
                refuse("the soft-iron matrix is singular or a mirror image (determinant <= 0)")
            refuse(f"the soft-iron matrix has condition number {soft_iron_condition(soft32):.3g} (Frobenius), "
                   f"above {SOFT_IRON_CONDITION_MAX:g}")
        for value in self.deviation_deg:
            if abs(value) > DEVIATION_MAX_DEG:
                refuse(f"deviation coefficient {value}° exceeds ±{DEVIATION_MAX_DEG:g}°")
        if self.field_uT != FIELD_UNKNOWN_UT and not FIELD_RANGE_UT[0] <= self.field_uT <= FIELD_RANGE_UT[1]:
            refuse(f"field strength {self.field_uT} µT is neither 0 (unknown) nor within "
                   f"[{FIELD_RANGE_UT[0]:g}, {FIELD_RANGE_UT[1]:g}] µT")
        if not DIP_RANGE_DEG[0] <= self.dip_deg <= DIP_RANGE_DEG[1]:
            refuse(f"dip angle {self.dip_deg}° is outside [{DIP_RANGE_DEG[0]:g}, {DIP_RANGE_DEG[1]:g}]")
        if self.quality_deg < 0:
            refuse(f"quality {self.quality_deg}° is negative")
        return self
