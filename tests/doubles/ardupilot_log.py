"""Write a sensor stream as an ArduPilot DataFlash log (.bin), the way a vehicle running ArduPilot logs it.

pymavlink reads DataFlash logs (DFReader) but has no writer, so this packs the binary by hand, from ArduPilot's
documented format (libraries/AP_Logger/LogStructure.h and the ArduPilot wiki's "Downloading and Analyzing Data
Logs"): every message is 0xA3 0x95, a one-byte type, then its fields little-endian; the log first describes each
type with an FMT message (type 128: Type, Length with the 3 header bytes, Name char[4], Format char[16],
Columns char[64]). Field layouts follow AP_InertialSensor's IMU, AP_Compass's MAG and AP_Param's PARM messages.

The MAG messages carry the field as ArduPilot corrects it (devices/mavlink/compass.py), in milligauss rounded to
int16, with OfsX..Z and MOX..Z logged beside.
"""

from __future__ import annotations

import struct

import numpy as np

from devices.mavlink import compass as ardupilot

HEADER = b"\xa3\x95"
_STRUCT = {"B": "B", "b": "b", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d", "Q": "Q", "q": "q",
           "n": "4s", "N": "16s", "Z": "64s"}
FORMATS = {  # name: (type id, format, columns), as ArduPilot declares them
    "FMT": (128, "BBnNZ", "Type,Length,Name,Format,Columns"),
    "PARM": (64, "QNff", "TimeUS,Name,Value,Default"),
    "IMU": (130, "QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
    "MAG": (131, "QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S"),
    # ArduPilot 3.x logged each instance as its own message, without the I field:
    "IMU2": (133, "QffffffIIfBBHH", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
    "MAG2": (134, "QhhhhhhhhhBI", "TimeUS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S"),
}
_STRUCT.update({"c": "h", "C": "H"})


def _struct_of(fmt: str) -> struct.Struct:
    return struct.Struct("<" + "".join(_STRUCT[c] for c in fmt))


class DataFlashWriter:
    """Messages in order, each type announced by an FMT message before its first use."""

    def __init__(self, names=("PARM", "IMU", "MAG")):
        self.chunks = [self._fmt("FMT")] + [self._fmt(name) for name in names]

    def _fmt(self, name: str) -> bytes:
        type_id, fmt, columns = FORMATS[name]
        length = 3 + _struct_of(fmt).size
        body = _struct_of("BBnNZ").pack(type_id, length, name.encode(), fmt.encode(), columns.encode())
        return HEADER + bytes([128]) + body

    def add(self, name: str, *values):
        type_id, fmt, _ = FORMATS[name]
        values = [v.encode() if isinstance(v, str) else v for v in values]
        self.chunks.append(HEADER + bytes([type_id]) + _struct_of(fmt).pack(*values))

    def to_bytes(self) -> bytes:
        return b"".join(self.chunks)


def compass_params(offsets_mG, diagonals=(1.0, 1.0, 1.0), offdiagonals=(0.0, 0.0, 0.0), scale=0.0, compass=1):
    """The COMPASS_* parameters of one compass, by ArduPilot's names."""
    values = [*offsets_mG, *diagonals, *offdiagonals, scale]
    return {name: float(v) for name, v in zip(ardupilot.calibration_params(compass), values)}


def vehicle_field(raw_mG, params: dict, motor_mG=(0.0, 0.0, 0.0), compass=1) -> np.ndarray:
    """The field a vehicle reports for raw readings (rows, mG), step by step as AP_Compass_Backend::correct_field
    goes: add the offsets, multiply by COMPASS_SCALE (when set, 0.85..1.4 here), by the DIA/ODI matrix, add the
    motor compensation. Written apart from devices.mavlink.compass so that the readers are tested against it."""
    get = lambda base, axis, default: params.get(ardupilot.param_name(base, compass, axis), default)  # noqa: E731
    field = np.asarray(raw_mG, float) + np.array([get("OFS", a, 0.0) for a in "XYZ"])
    scale = get("SCALE", "", 0.0)
    if 0.85 <= scale <= 1.4:
        field = field * scale
    dx, dy, dz = (get("DIA", a, 1.0) for a in "XYZ")
    ox, oy, oz = (get("ODI", a, 0.0) for a in "XYZ")
    x, y, z = field.T
    field = np.column_stack([dx * x + ox * y + oy * z, ox * x + dy * y + oz * z, oy * x + oz * y + dz * z])
    return field + np.asarray(motor_mG, float)


def write_dataflash(path, t, accel, gyro, mag_uT, params: dict, *, boot_us: int = 20_000_000, mag_lead_us: int = 0,
                    imu_instance: int = 0, compass: int = 1, motor_mG=(0.0, 0.0, 0.0), old_names: bool = False):
    """A log of one IMU and one compass: IMU rows at times `t` (s, from `boot_us` after boot), a MAG message for
    each row whose `mag_uT` is finite. A reading is ArduPilot's mean of the samples since the previous compass
    read (AP_Compass_Backend::accumulate_sample / drain_accumulated_samples), logged at that read: a reading
    centred at its row's time, `mag_lead_us` before it, is logged half a compass period later. `params`
    (COMPASS_*) are logged first and applied to the field.
    `old_names`: the second IMU and compass as IMU2 / MAG2 messages without an I field, as ArduPilot 3.x wrote."""
    log = DataFlashWriter(("PARM", "IMU", "MAG", "IMU2", "MAG2") if old_names else ("PARM", "IMU", "MAG"))
    for name, value in params.items():
        log.add("PARM", boot_us, name, float(value), float(value))
    t_us = boot_us + np.round(np.asarray(t) * 1e6).astype(np.int64)
    mag_uT = np.asarray(mag_uT, float)
    has_mag = np.isfinite(mag_uT[:, 0])
    field = np.full(mag_uT.shape, np.nan)
    field[has_mag] = vehicle_field(mag_uT[has_mag] * 10.0, params, motor_mG, compass)
    ofs = [int(params.get(ardupilot.param_name("OFS", compass, a), 0.0)) for a in "XYZ"]  # C's cut to int16
    half_period_us = int(np.median(np.diff(t_us[has_mag]))) // 2 if has_mag.sum() > 1 else 0
    motor = [int(round(v)) for v in motor_mG]
    for i, ti in enumerate(t_us):
        if has_mag[i]:
            mx, my, mz = (int(round(v)) for v in field[i])
            mag_t = int(ti) - mag_lead_us + half_period_us
            if old_names and compass == 2:
                log.add("MAG2", mag_t, mx, my, mz, *ofs, *motor, 1, mag_t)
            else:
                log.add("MAG", mag_t, compass - 1, mx, my, mz, *ofs, *motor, 1, mag_t)
        imu = [*map(float, gyro[i]), *map(float, accel[i]), 0, 0, 25.0, 1, 1, 400, 400]
        if old_names and imu_instance == 1:
            log.add("IMU2", int(ti), *imu)
        else:
            log.add("IMU", int(ti), imu_instance, *imu)
    data = log.to_bytes()
    with open(path, "wb") as out:
        out.write(data)
    return len(data)
