"""ArduPilot DataFlash logs (.bin) as recordings: one IMU, one compass made raw, the calibration the vehicle flew
with, and the autopilot's own attitude, current and throttle beside them.

The bytes are read by magcal.logs.dataflash_format; every field is taken by its name in the log's own FMT records,
never by position, so every layout from ArduPilot 3.x to 4.6 reads the same way:
- time: TimeUS (µs since boot) or, in 3.x logs, TimeMS (ms);
- instances: IMU/IMU2/IMU3 and MAG/MAG2/MAG3 in 3.x, or IMU and MAG with an instance field I (FMTU's '#');
- IMU: GyrX..Z (rad/s), AccX..Z (m/s²), body frame FRD (level and still, AccZ reads about -9.8);
- MAG: MagX..Z, the field as ArduPilot corrected it (int16, milligauss), with OfsX..Z (the offsets in force) and
  the motor compensation applied, MOX..Z (4.x) or MOfsX..Z (3.x).
The raw field is recovered by undoing that correction (devices/mavlink/compass.py) with the COMPASS_* values of
the PARM rows in force at each reading, as pymavlink's tools/magfit_WMM.py (MAVExplorer's MagFit) does.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from devices.mavlink import compass as ardupilot
from magcal.calibration import Calibration, CalibrationError
from magcal.errors import RecordingError
from magcal.logs.dataflash_format import read_dataflash_log
from magcal.logs.merge import merge_streams

MILLIGAUSS_UT = 0.1
_IMU_FIELDS = ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ")
_NAMES = ("IMU", "IMU2", "IMU3", "MAG", "MAG2", "MAG3", "PARM", "ATT", "GPS", "CURR", "BAT", "CTUN", "MSG", "VER")
# A clock that steps back by more than this starts a new boot (logs joined end to end).
_REBOOT_STEP_US = 1_000_000


def read_dataflash(path, compass: int = 1, imu_instance: int = 1) -> dict:
    """A DataFlash log as the keyword arguments of magcal.recording.Recording: IMU `imu_instance` and compass
    `compass` (both counted from 1), the log's calibration as `current`, extra columns ref_yaw, ref_roll,
    ref_pitch (deg), batt_current (A) and throttle (0..1) where the log has them."""
    path = Path(path)
    log = read_dataflash_log(path, _NAMES)
    imus, mags = _instances(log, "IMU"), _instances(log, "MAG")
    _refuse_missing(path, log, imus, mags, imu_instance, compass)
    imu, mag = imus[imu_instance], mags[compass]
    metadata = {"log": "ardupilot-dataflash", "log_file": path.name, "compass": str(compass),
                "imu_instance": str(imu_instance)}

    first, last, segments = _boot_segment(imu)
    if segments > 1:
        metadata["log_boots"] = f"{segments} (the clock restarts); the longest is read"
    imu, mag = _within(imu, first, last), _within(mag, first, last)
    if len(mag["t"]) == 0:
        raise RecordingError(path, None, f"has no MAG messages of compass {compass} during the IMU's longest boot")
    imu_t, imu_rows = _imu_rows(path, imu, metadata)

    params, changes = _compass_params(log, compass, last)
    mag_t, raw_mG, logged_offsets = _raw_field(path, mag, params, compass, metadata)
    current = _current_calibration(params[-1][1], compass, changes, metadata)
    metadata["logged_offsets_mG"] = " ".join(f"{v:g}" for v in logged_offsets)
    metadata["compasses"] = ",".join(map(str, sorted(mags)))
    metadata["imus"] = ",".join(map(str, sorted(imus)))
    metadata.update(_position(log, first, last))
    vehicle = _vehicle(log)
    if vehicle:
        metadata["vehicle"] = vehicle
    metadata.update(_damage(log))

    fields = merge_streams(imu_t, imu_rows[:, 3:6], imu_rows[:, 0:3], mag_t, raw_mG * MILLIGAUSS_UT, 1e-6, metadata,
                           source=str(path))
    fields["extra"] = _extra_columns(log, imu_t, first, last)
    fields["current"] = current
    return fields


# ---------------------------------------------------------------------------------------------------------------
# Streams


def _ticks_us(messages) -> np.ndarray | None:
    """Each message's time in µs since boot, from TimeUS or (3.x) TimeMS; None when it has neither."""
    if "TimeUS" in messages:
        return messages["TimeUS"].astype(np.int64)
    if "TimeMS" in messages:
        return messages["TimeMS"].astype(np.int64) * 1000
    return None


def _instances(log, base: str) -> dict[int, dict]:
    """instance (from 1) -> {"t": µs, "offsets": file offsets, column: values} of IMU or MAG, from IMU/IMU2/IMU3
    in 3.x logs or one name with an instance column (FMTU's '#', else I)."""
    found = {}
    for name in (base, f"{base}2", f"{base}3"):
        messages = log.get(name)
        if messages is None:
            continue
        t = _ticks_us(messages)
        if t is None:
            continue
        field = messages.format.instance_field or ("I" if "I" in messages else None)
        numbers = (messages[field].astype(int) + 1 if field else
                   np.full(len(messages), int(name[len(base):] or 1)))
        for number in np.unique(numbers):
            rows = numbers == number
            stream = {column: values[rows] for column, values in messages.columns.items()}
            stream.update(t=t[rows], offsets=messages.offsets[rows], name=name)
            found.setdefault(int(number), stream)
    return found


def _boot_segment(imu: dict) -> tuple[int, int, int]:
    """(first, last file offset, number of boots) of the longest run of IMU messages whose clock does not restart."""
    t, offsets = imu["t"], imu["offsets"]
    cuts = np.flatnonzero(np.diff(t) < -_REBOOT_STEP_US) + 1
    starts, ends = np.r_[0, cuts], np.r_[cuts, len(t)]
    longest = int(np.argmax(ends - starts))
    # from just after the previous boot's last IMU message to this boot's end: its PARM, GPS... rows come first
    first = int(offsets[starts[longest] - 1]) + 1 if longest else 0
    last = int(offsets[ends[longest]]) if ends[longest] < len(t) else np.iinfo(np.int64).max
    return first, last, len(starts)


def _within(stream: dict, first: int, last: int) -> dict:
    rows = (stream["offsets"] >= first) & (stream["offsets"] < last)
    return {k: (v[rows] if isinstance(v, np.ndarray) else v) for k, v in stream.items()}


def _imu_rows(path, imu: dict, metadata: dict):
    """IMU times (µs) and rows GyrX..Z, AccX..Z, in time order; repeated times keep their first sample."""
    missing = [f for f in _IMU_FIELDS if f not in imu]
    if missing:
        raise RecordingError(path, None, f"its {imu['name']} messages have no {', '.join(missing)}")
    t = imu["t"]
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.r_[True, np.diff(t) > 0]
    if not keep.all():
        metadata["imu_repeated_times_dropped"] = str(int((~keep).sum()))
    rows = np.column_stack([imu[f][order] for f in _IMU_FIELDS]).astype(float)
    return t[keep], rows[keep]


# ---------------------------------------------------------------------------------------------------------------
# The compass: its calibration in force, the raw field, the cadence


def _compass_params(log, compass: int, last: int):
    """[(file offset from which it holds, {COMPASS_* name: value})] in log order, up to `last`, and the number of
    times the compass's own calibration (OFS, DIA, ODI, SCALE) changed after it was first complete in the log."""
    sets, params = [(0, {})], {}
    parm = log.get("PARM")
    own = set(ardupilot.calibration_params(compass))
    changes = 0
    if parm is not None and {"Name", "Value"} <= set(parm.columns):
        for offset, name, value in zip(parm.offsets, parm["Name"], parm["Value"]):
            if offset >= last or not name.startswith("COMPASS_") or params.get(name) == float(value):
                continue
            changes += name in own and name in params
            params[name] = float(value)
            sets.append((int(offset), dict(params)))
    return sets, changes


def _raw_field(path, mag: dict, params: list, compass: int, metadata: dict):
    """(times µs, raw field mG, the last logged offsets) of the compass's new readings, each stamped at the centre
    of its averaging window.

    The cadence, from ArduPilot's AP_Compass: the backend adds every sensor sample to an accumulator
    (AP_Compass_Backend::accumulate_sample), and each Compass::read, called by the vehicle at its compass rate
    (10 Hz on ArduCopter), publishes their mean, empties it and sets last_update_usec
    (drain_accumulated_samples, publish_filtered_field); MAG is logged after that read, with last_update_usec as
    its S field in 4.x (AP_Logger Write_Compass_instance). A read that found no new sample leaves the field and S
    as they were, so a MAG message repeating the previous one is not a new reading: new readings are told by a new
    S, or, in logs without S, by a new value. A reading is the mean over the period before its read, so its
    centre is half a period earlier; the period is measured in the log (the median step between new readings)."""
    for base, columns in (("field", ("MagX", "MagY", "MagZ")), ("offsets", ("OfsX", "OfsY", "OfsZ"))):
        missing = [c for c in columns if c not in mag]
        if missing:
            raise RecordingError(path, None, f"its {mag['name']} messages have no {', '.join(missing)} ({base})")
    motor_columns = next((c for c in (("MOX", "MOY", "MOZ"), ("MOfsX", "MOfsY", "MOfsZ")) if all(x in mag for x in c)),
                         None)
    order = np.argsort(mag["t"], kind="stable")
    t, offsets = mag["t"][order], mag["offsets"][order]
    field = np.column_stack([mag[c][order] for c in ("MagX", "MagY", "MagZ")]).astype(float)
    logged = np.column_stack([mag[c][order] for c in ("OfsX", "OfsY", "OfsZ")]).astype(float)
    motor = (np.column_stack([mag[c][order] for c in motor_columns]).astype(float) if motor_columns
             else np.zeros_like(field))

    read_at = _read_times(t, mag["S"][order]) if "S" in mag else None
    if read_at is not None:
        new = np.r_[True, read_at[1:] != read_at[:-1]]
        t = read_at
    else:
        new = np.r_[True, np.any(field[1:] != field[:-1], axis=1)]
    if not new.all():
        metadata["mag_repeats_dropped"] = str(int((~new).sum()))
    t, offsets, field, logged, motor = t[new], offsets[new], field[new], logged[new], motor[new]
    period_us = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    metadata["mag_window_s"] = f"{period_us * 1e-6:.4g}"

    raw = np.empty_like(field)
    version = np.searchsorted([offset for offset, _ in params], offsets, side="right") - 1
    for v in np.unique(version):
        rows = version == v
        ofs_param, matrix, scale = ardupilot.correction_of(params[v][1], compass)
        # MAG logs the offsets cut to int16; where they agree with COMPASS_OFS the exact value is the parameter's.
        ofs = np.where(np.abs(logged[rows] - ofs_param) < 1.0, ofs_param, logged[rows])
        raw[rows] = ardupilot.undo(field[rows], ofs, matrix, scale, motor[rows])
    stamped = np.round(t - period_us / 2).astype(np.int64)
    return stamped, raw, logged[-1]


def _read_times(log_us: np.ndarray, s_us: np.ndarray) -> np.ndarray | None:
    """The compass reads' times (µs since boot) from S, last_update_usec as uint32 µs (it wraps every 71.6 min),
    unwrapped against the log time; None when S does not look like that clock (a read after its log time, or more
    than a second before it)."""
    behind = (log_us - s_us.astype(np.int64)) % (1 << 32)
    if not len(behind) or behind.max() > 1_000_000:
        return None
    return log_us - behind


def _current_calibration(params: dict, compass: int, changes: int, metadata: dict) -> Calibration:
    """The calibration in force at the end of the log, as a magcal Calibration (identity when the log holds none of
    the compass's COMPASS_* values)."""
    names = [*ardupilot.calibration_params(compass), ardupilot.param_name("MOTCT"),
             *(ardupilot.param_name("MOT", compass, a) for a in "XYZ"), ardupilot.param_name("ORIENT", compass)]
    present = {name: params[name] for name in names if name in params}
    in_log = any(name in params for name in ardupilot.calibration_params(compass))
    metadata["compass_params_in_log"] = "yes" if in_log else "no"
    if not in_log:
        return Calibration.identity(heading_mode="tilt")
    if changes:
        metadata["compass_calibration_changes"] = f"{changes} value(s) changed during the log; the last are current"
    hard, soft = ardupilot.as_hard_soft(params, compass)
    try:
        return Calibration(hard_iron=hard, soft_iron=soft, deviation=np.zeros(5), heading_mode="tilt",
                           field_uT=float("nan"), dip_deg=float("nan"), method="flown",
                           device={"autopilot": "ardupilot", "compass": compass, "params": present})
    except CalibrationError as exc:
        metadata["compass_params_unusable"] = str(exc)
        return Calibration.identity(heading_mode="tilt")


# ---------------------------------------------------------------------------------------------------------------
# The autopilot's own figures beside the IMU rows


def _extra_columns(log, imu_t: np.ndarray, first: int, last: int) -> dict[str, np.ndarray]:
    """ref_roll, ref_pitch, ref_yaw (deg, ATT), batt_current (A), throttle (0..1), each value on the first IMU row
    at or after its time (as merge_streams places the magnetometer), NaN elsewhere."""
    extra = {}
    att = _one_instance(log, "ATT", first, last)
    if att is not None:
        for column, name in (("Roll", "ref_roll"), ("Pitch", "ref_pitch"), ("Yaw", "ref_yaw")):
            if column in att:
                extra[name] = _place(imu_t, att["t"], att[column])
    current = _battery_current(log, first, last)
    if current is not None:
        extra["batt_current"] = _place(imu_t, *current)
    throttle = _throttle(log, first, last)
    if throttle is not None:
        extra["throttle"] = _place(imu_t, *throttle)
    return extra


def _one_instance(log, name: str, first: int, last: int) -> dict | None:
    """The messages of `name` from its first instance (I, Inst or FMTU's '#' equal to 0), within the boot read."""
    messages = log.get(name)
    if messages is None or (t := _ticks_us(messages)) is None:
        return None
    rows = (messages.offsets >= first) & (messages.offsets < last)
    field = messages.format.instance_field or next((f for f in ("I", "Inst", "Instance") if f in messages), None)
    if field:
        rows &= messages[field] == 0
    if not rows.any():
        return None
    stream = {column: values[rows] for column, values in messages.columns.items()}
    stream.update(t=t[rows], format=messages.format)
    return stream


def _battery_current(log, first, last):
    """(times, amps): BAT.Curr (4.x, float A) or CURR.Curr (3.x: int16 centiamps, ArduPilot logging
    current_amps * 100; a c or f field is already in A)."""
    for name in ("BAT", "CURR"):
        stream = _one_instance(log, name, first, last)
        if stream is None or "Curr" not in stream:
            continue
        fmt = stream["format"]
        char = fmt.format[fmt.columns.index("Curr")]
        values = stream["Curr"].astype(float)
        if "Curr" in fmt.multipliers and char not in "cCeEL":
            values = values * fmt.multipliers["Curr"]  # FMTU says what one count is
        elif char in "hHiI":
            values = values / 100.0
        return stream["t"], values
    return None


def _throttle(log, first, last):
    """(times, 0..1) from CTUN: ThO on copters and subs (a float 0..1, its CTUN has ThI/ThH), ThrOut on ArduCopter
    3.x (0..1000), ThO on planes (-100..100 percent, its CTUN has NavRoll)."""
    ctun = _one_instance(log, "CTUN", first, last)
    if ctun is None:
        return None
    if "ThO" in ctun and ("ThH" in ctun or "ThI" in ctun):
        return ctun["t"], ctun["ThO"].astype(float)
    if "ThrOut" in ctun:
        return ctun["t"], ctun["ThrOut"].astype(float) / 1000.0
    if "ThO" in ctun and "NavRoll" in ctun:
        return ctun["t"], ctun["ThO"].astype(float) / 100.0
    return None


def _place(imu_t: np.ndarray, ticks: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Values on IMU rows by merge_streams' rule: the first row at or after each time, the later of two on one row,
    none past the last row or more than one IMU period before the first."""
    order = np.argsort(ticks, kind="stable")
    ticks, values = ticks[order], np.asarray(values, float)[order]
    period = int(np.median(np.diff(imu_t))) if len(imu_t) > 1 else 0
    rows = np.searchsorted(imu_t, ticks, side="left")
    keep = (rows < len(imu_t)) & (ticks >= imu_t[0] - period)
    rows, values = rows[keep], values[keep]
    last = np.append(rows[1:] != rows[:-1], True) if len(rows) else np.zeros(0, bool)
    placed = np.full(len(imu_t), np.nan)
    placed[rows[last]] = values[last]
    return placed


# ---------------------------------------------------------------------------------------------------------------
# Metadata


def _position(log, first, last) -> dict:
    """gps_lat, gps_lon (deg), gps_alt_m of the first GPS message with a 3-D fix (Status >= 3)."""
    gps = _one_instance(log, "GPS", first, last)
    if gps is None or "Status" not in gps or "Lat" not in gps:
        return {}
    lon = next((gps[c] for c in ("Lng", "Lon") if c in gps), None)
    fixed = np.flatnonzero(gps["Status"] >= 3)
    if lon is None or not len(fixed):
        return {}
    i = fixed[0]
    out = {"gps_lat": f"{float(gps['Lat'][i]):.7f}", "gps_lon": f"{float(lon[i]):.7f}"}
    if "Alt" in gps:
        out["gps_alt_m"] = f"{float(gps['Alt'][i]):.2f}"
    return out


_FIRMWARE = re.compile(r"^(?:APM:)?[A-Za-z][\w-]* V\d+\.\d+")


def _vehicle(log) -> str | None:
    """The firmware line a vehicle logs at boot ("ArduCopter V4.5.7 (2a3dc4b7)", "APM:Copter V3.3-dev ...")."""
    for name, column in (("MSG", "Message"), ("VER", "FWS")):
        messages = log.get(name)
        if messages is not None and column in messages:
            text = next((str(m).strip() for m in messages[column] if _FIRMWARE.match(str(m).strip())), None)
            if text:
                return text
    return None


def _damage(log) -> dict:
    out = {}
    if log.skipped_bytes:
        out["log_damaged_bytes_skipped"] = f"{log.skipped_bytes} in {log.resyncs} place(s)"
    if log.trailing_bytes:
        out["log_trailing_bytes"] = str(log.trailing_bytes)
    return out


def _refuse_missing(path, log, imus: dict, mags: dict, imu_instance: int, compass: int) -> None:
    """Name what is missing and what the log holds instead."""
    missing = []
    if imu_instance not in imus:
        missing.append(f"IMU messages of IMU {imu_instance}")
    if compass not in mags:
        missing.append(f"MAG messages of compass {compass}")
    if not missing:
        return
    held = []
    for kind, found in (("IMU", imus), ("MAG", mags)):
        held.append(f"{kind} of instance {', '.join(map(str, sorted(found)))}" if found
                    else f"no {kind} messages at all")
    if not imus or not mags:
        others = sorted((n for n, c in log.counts.items() if c and n not in ("FMT", "FMTU", "UNIT", "MULT")),
                        key=lambda n: -log.counts[n])
        held.append(f"its messages are {', '.join(others[:12])}{', ...' if len(others) > 12 else ''}" if others
                    else "no messages besides their formats")
    hints = [option for option, wanted, found in (("--imu-instance", imu_instance, imus), ("--compass", compass, mags))
             if wanted not in found and found]
    hint = f" (pick another with {' or '.join(hints)})" if hints else ""
    raise RecordingError(path, None, f"has no {' and no '.join(missing)}; it holds {'; '.join(held)}{hint}")
