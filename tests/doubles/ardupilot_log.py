"""Write a sensor stream as an ArduPilot DataFlash log (.bin), the way a vehicle running ArduPilot logs it, in the
layout of ArduPilot 4.x or of ArduCopter 3.3.

pymavlink reads DataFlash logs (DFReader) but has no writer, so this packs the binary by hand, from ArduPilot's
documented format (libraries/AP_Logger/LogStructure.h and the ArduPilot wiki's "Downloading and Analyzing Data
Logs"): every message is 0xA3 0x95, a one-byte type, then its fields little-endian; the log first describes each
type with an FMT message (type 128: Type, Length with the 3 header bytes, Name char[4], Format char[16],
Columns char[64]).
- 4.x (AP_Logger, AP_InertialSensor, AP_Compass, AP_BattMonitor, AP_GPS LogStructure.h; ArduCopter Log.cpp):
  TimeUS; one IMU and one MAG message name with an instance field I (FMTU marks it '#'); MAG's motor
  compensation as MOX..Z and S, the compass's last_update_usec; the FMT of a type written just before its first
  use (AP_Logger_Backend::Write_Format on demand), with its FMTU, and the UNIT and MULT tables.
- 3.3 (the layout of a real ArduCopter V3.3 log, dronekit-la-testdata's log171.bin): TimeMS; IMU, IMU2 and
  MAG, MAG2 names without an instance field; MOfsX..Z; PARM without a time; CURR with centiamps; every FMT first.
- old_names (ArduPilot 3.4-3.6): TimeUS, but the second IMU and compass as IMU2 / MAG2 without an I field.

The MAG messages carry the field as ArduPilot corrects it (devices/mavlink/compass.py), in milligauss cut to
int16, with OfsX..Z and the motor compensation logged beside. A reading is the compass's mean of the samples since
its previous read (AP_Compass_Backend::accumulate_sample / drain_accumulated_samples), logged at that read.
"""

from __future__ import annotations

import struct

import numpy as np

from devices.mavlink import compass as ardupilot

HEADER = b"\xa3\x95"
_STRUCT = {"B": "B", "b": "b", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d", "Q": "Q", "q": "q",
           "n": "4s", "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i", "E": "I", "L": "i", "M": "B"}
_FMT = (128, "BBnNZ", "Type,Length,Name,Format,Columns")
# name: (type id, format, columns[, units, multipliers]), as ArduPilot declares them
FORMATS = {
    "FMT": _FMT,
    "UNIT": (177, "QbZ", "TimeUS,Id,Label"),
    "FMTU": (176, "QBNN", "TimeUS,FmtType,UnitIds,MultIds"),
    "MULT": (178, "Qbd", "TimeUS,Id,Mult"),
    "PARM": (64, "QNff", "TimeUS,Name,Value,Default", "s---", "F---"),
    "IMU": (130, "QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz",
            "s#EEEooo--O--zz", "F-000000-----00"),
    "MAG": (131, "QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S",
            "s#GGGGGGGGG-s", "F-CCCCCCCCC-F"),
    "ATT": (132, "QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF",
            "sddddhhdh-", "FBBBBBBBB-"),
    "GPS": (133, "QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
            "s#-s-S-DUmnhnh-", "F--C-0BGGB000--"),
    "BAT": (134, "QBfffffcf", "TimeUS,Inst,Volt,VoltR,Curr,CurrTot,EnrgTot,Temp,Res", "s#vvAaXOw", "F-000C0?0"),
    "CTUN": (135, "Qffffffefffhh", "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt,DCRt,CRt",
             "s----mmmmmmnn", "F----00B000BB"),
    "MSG": (136, "QZ", "TimeUS,Message", "s-", "F-"),
    # ArduPilot 3.4-3.6 logged each instance as its own message, without the I field:
    "IMU2": (137, "QffffffIIfBBHH", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
    "MAG2": (138, "QhhhhhhhhhBI", "TimeUS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S"),
}
# ArduCopter 3.3, as log171.bin declares them
FORMATS_3_3 = {
    "FMT": _FMT,
    "PARM": (129, "Nf", "Name,Value"),
    "GPS": (130, "BIHBcLLeeEefI", "Status,TimeMS,Week,NSats,HDop,Lat,Lng,RelAlt,Alt,Spd,GCrs,VZ,T"),
    "IMU": (131, "IffffffIIf", "TimeMS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,ErrG,ErrA,Temp"),
    "MSG": (132, "Z", "Message"),
    "IMU2": (135, "IffffffIIf", "TimeMS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,ErrG,ErrA,Temp"),
    "CTUN": (4, "Ihhhffecchh", "TimeMS,ThrIn,AngBst,ThrOut,DAlt,Alt,BarAlt,DSAlt,SAlt,DCRt,CRt"),
    "ATT": (165, "IccccCCCC", "TimeMS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw"),
    "CURR": (166, "IhhhHfh", "TimeMS,Throttle,Volt,Curr,Vcc,CurrTot,Volt2"),
    "MAG": (167, "IhhhhhhhhhB", "TimeMS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOfsX,MOfsY,MOfsZ,Health"),
    "MAG2": (168, "IhhhhhhhhhB", "TimeMS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOfsX,MOfsY,MOfsZ,Health"),
}
# AP_Logger's log_Units and log_Multipliers (the entries these formats use)
UNITS = {"-": "", "#": "instance", "s": "s", "E": "rad/s", "o": "m/s/s", "O": "degC", "z": "Hz", "G": "Gauss",
         "d": "deg", "h": "degheading", "S": "satellites", "D": "deglatitude", "U": "deglongitude", "m": "m",
         "n": "m/s", "v": "V", "A": "A", "a": "Ah", "X": "W.h", "w": "Ohm"}
MULTIPLIERS = {"-": 0.0, "?": 1.0, "0": 1.0, "B": 1e-2, "C": 1e-3, "F": 1e-6, "G": 1e-7}


def _struct_of(fmt: str) -> struct.Struct:
    return struct.Struct("<" + "".join(_STRUCT[c] for c in fmt))


class DataFlashWriter:
    """Messages in order. `lazy`: each type's FMT (and FMTU) is written just before its first message, as
    ArduPilot 4.x does; otherwise every type of `names` is described at the start, as 3.x did."""

    def __init__(self, names=("PARM", "IMU", "MAG"), formats=None, lazy=False, units=False):
        self.formats = FORMATS if formats is None else formats
        self.lazy, self.units = lazy, units
        self.declared: set[str] = set()
        self.chunks: list[bytes] = []
        self.declare("FMT")
        if units:
            for name in ("UNIT", "MULT", "FMTU"):
                self.declare(name)
            for unit_id, label in UNITS.items():
                self.add("UNIT", 0, ord(unit_id), label)
            for mult_id, value in MULTIPLIERS.items():
                self.add("MULT", 0, ord(mult_id), value)
        if not lazy:
            for name in names:
                self.declare(name)

    def declare(self, name: str) -> None:
        if name in self.declared:
            return
        self.declared.add(name)
        type_id, fmt, columns, *units = self.formats[name]
        length = 3 + _struct_of(fmt).size
        body = _struct_of("BBnNZ").pack(type_id, length, name.encode(), fmt.encode(), columns.encode())
        self.chunks.append(HEADER + bytes([128]) + body)
        if self.units and units:
            self.add("FMTU", 0, type_id, units[0], units[1])

    def add(self, name: str, *values):
        self.declare(name)
        type_id, fmt, *_ = self.formats[name]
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
                    imu_instance: int = 0, compass: int = 1, motor_mG=(0.0, 0.0, 0.0), old_names: bool = False,
                    layout: str = "4.x", repeats=(), attitude=None, battery_A=None, throttle=None, gps=None,
                    vehicle: str | None = None, params_later: dict | None = None):
    """A log of one IMU and one compass: IMU rows at times `t` (s, from `boot_us` after boot), a MAG message for
    each row whose `mag_uT` is finite. A reading centred at its row's time, `mag_lead_us` before it, is logged
    half a compass period later (it is the mean of the period before its read). `params` (COMPASS_*) are logged
    first and applied to the field; `params_later`, logged halfway, replace them from then on.

    `layout` "4.x" or "3.3" (see the module); `old_names`: IMU2/MAG2 names in the 4.x layout (3.4-3.6).
    `repeats`: indices of readings after which the compass is read with no new sample, so ArduPilot logs the
    same value (and S) again half a period later. `attitude` (roll, pitch, yaw degrees per row), `battery_A` and
    `throttle` (0..1, per row) are logged as ATT, BAT/CURR and CTUN on every 5th row; `gps` (lat, lon, alt_m) as one
    GPS message without a fix, then fixed ones; `vehicle` as a MSG line."""
    old = layout == "3.3"
    names = ("PARM", "IMU", "MAG", "IMU2", "MAG2") if old_names else ("PARM", "IMU", "MAG")
    log = (DataFlashWriter(tuple(FORMATS_3_3), formats=FORMATS_3_3) if old
           else DataFlashWriter(names, lazy=not old_names, units=not old_names))
    if vehicle:
        log.add("MSG", vehicle) if old else log.add("MSG", boot_us, vehicle)
    _write_params(log, params, boot_us, old)
    t_us = boot_us + np.round(np.asarray(t) * 1e6).astype(np.int64)
    mag_uT = np.asarray(mag_uT, float)
    has_mag = np.isfinite(mag_uT[:, 0])
    half_period_us = int(np.median(np.diff(t_us[has_mag]))) // 2 if has_mag.sum() > 1 else 0
    halfway = len(t_us) // 2
    in_force = params
    field = _logged_field(mag_uT, has_mag, params, motor_mG, compass)
    repeats = set(repeats)
    pending = []  # MAG messages due later: (log time, message values)
    reading = 0
    for i, ti in enumerate(t_us):
        if params_later is not None and i == halfway:  # readings made with the old values are logged first
            for item in pending:
                _write_mag(log, *item, compass=compass, old=old, old_names=old_names)
            pending = []
            _write_params(log, params_later, int(ti), old)
            in_force = {**params, **params_later}
            field = _logged_field(mag_uT, has_mag, in_force, motor_mG, compass)
        while pending and pending[0][0] <= ti:
            _write_mag(log, *pending.pop(0), compass=compass, old=old, old_names=old_names)
        if has_mag[i]:
            logged_at = int(ti) - mag_lead_us + half_period_us
            ofs = [int(in_force.get(ardupilot.param_name("OFS", compass, a), 0.0)) for a in "XYZ"]  # C's int16 cut
            values = ([int(round(v)) for v in field[i]], ofs, [int(round(v)) for v in motor_mG], logged_at)
            pending.append((logged_at, values))
            if reading in repeats:  # the next read finds no new sample: the same value and S, one period on
                pending.append((logged_at + 2 * half_period_us, values))
            reading += 1
        _write_imu(log, int(ti), gyro[i], accel[i], imu_instance, old, old_names)
        if i % 5 == 0:
            _write_context(log, int(ti), i, attitude, battery_A, throttle, gps, old)
    for item in pending:
        _write_mag(log, *item, compass=compass, old=old, old_names=old_names)
    data = log.to_bytes()
    with open(path, "wb") as out:
        out.write(data)
    return len(data)


def _logged_field(mag_uT, has_mag, params, motor_mG, compass):
    field = np.full(mag_uT.shape, np.nan)
    field[has_mag] = vehicle_field(mag_uT[has_mag] * 10.0, params, motor_mG, compass)
    return field


def _write_params(log, params, time_us, old):
    for name, value in params.items():
        log.add("PARM", name, float(value)) if old else log.add("PARM", time_us, name, float(value), float(value))


def _write_imu(log, time_us, gyro, accel, instance, old, old_names):
    gyro, accel = [float(v) for v in gyro], [float(v) for v in accel]
    if old:
        log.add("IMU2" if instance == 1 else "IMU", time_us // 1000, *gyro, *accel, 0, 0, 25.0)
    elif old_names and instance == 1:
        log.add("IMU2", time_us, *gyro, *accel, 0, 0, 25.0, 1, 1, 400, 400)
    else:
        log.add("IMU", time_us, instance, *gyro, *accel, 0, 0, 25.0, 1, 1, 400, 400)


def _write_mag(log, time_us, values, compass, old, old_names):
    field, ofs, motor, read_us = values
    if old:
        log.add("MAG2" if compass == 2 else "MAG", time_us // 1000, *field, *ofs, *motor, 1)
    elif old_names and compass == 2:
        log.add("MAG2", time_us, *field, *ofs, *motor, 1, read_us % (1 << 32))
    else:
        log.add("MAG", time_us, compass - 1, *field, *ofs, *motor, 1, read_us % (1 << 32))


def _write_context(log, time_us, i, attitude, battery_A, throttle, gps, old):
    stamp = time_us // 1000 if old else time_us
    if attitude is not None:
        roll, pitch, yaw = (int(round(float(a[i]) * 100)) for a in attitude)
        log.add("ATT", stamp, roll, roll, pitch, pitch, yaw % 36000, yaw % 36000, 0, 0, *(() if old else (3,)))
    if battery_A is not None or throttle is not None:
        amps = 0.0 if battery_A is None else float(battery_A[i])
        thr = 0.0 if throttle is None else float(throttle[i])
        if old:
            log.add("CURR", stamp, int(thr * 1000), 1600, int(round(amps * 100)), 5000, 0.0, 0)
            log.add("CTUN", stamp, 0, 0, int(round(thr * 1000)), 0.0, 0.0, 0, 0, 0, 0, 0)
        else:
            log.add("BAT", stamp, 0, 16.0, 16.0, amps, 0.0, 0.0, 2500, 0.01)
            log.add("CTUN", stamp, thr, 0.0, thr, 0.4, 0.0, 0.0, 0, 0.0, 0.0, 0.0, 0, 0)
    if gps is not None:
        lat, lon, alt = gps
        status = 1 if i == 0 else 3
        ilat, ilon, ialt = int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 100))
        if old:
            log.add("GPS", status, 0, 0, 9, 120, ilat, ilon, 0, ialt, 0, 0, 0.0, stamp)
        else:
            log.add("GPS", stamp, 0, status, 0, 0, 9, 120, ilat, ilon, ialt, 0.0, 0.0, 0.0, 0.0, 1)
