"""ArduPilot DataFlash logs (.bin) as recordings, read with pymavlink's DFReader.

Facts from ArduPilot (libraries/AP_InertialSensor/LogStructure.h, libraries/AP_Compass/LogStructure.h):
- IMU: TimeUS (µs since boot), I (instance), GyrX..Z in rad/s, AccX..Z in m/s², in the body frame, which is
  FRD already (level and still, AccZ reads about -9.8). Old logs name instances IMU, IMU2, IMU3 and have no I.
- MAG: TimeUS, I, MagX..Z, OfsX..Z (the offsets in force), MOX..Z (the motor compensation applied), int16 in
  milligauss (units G, multiplier 1e-3); old logs name instances MAG, MAG2, MAG3.
- MagX is the corrected field, made from the sensor's raw field as devices/mavlink/compass.py describes.
The raw field is recovered by undoing that, as pymavlink's tools/magfit_WMM.py (MAVExplorer's MagFit) does, with
the offsets logged beside each reading and the COMPASS_* values of the PARM messages in force at its time.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np

from devices.mavlink import compass as ardupilot
from magcal.errors import RecordingError, UsageError
from magcal.logs.merge import merge_streams

MILLIGAUSS_UT = 0.1
_IMU_FIELDS = ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ")
_MAG_FIELDS = ("MagX", "MagY", "MagZ", "OfsX", "OfsY", "OfsZ")


def read_dataflash(path, compass: int = 1, imu_instance: int = 1):
    """A DataFlash log as a recording's fields (magcal.logs.merge): IMU instance `imu_instance` and compass
    `compass`, both counted from 1."""
    path = Path(path)
    reader = _open(path)
    imu_names, mag_names = _instance_names("IMU", imu_instance), _instance_names("MAG", compass)
    imu_t, imu_rows, mag_t, mag_rows, versions = [], [], [], [], []
    params, param_sets, seen = {}, [{}], {}
    wanted = ["PARM", "IMU", "IMU2", "IMU3", "MAG", "MAG2", "MAG3"]  # all instances, to say which exist
    with contextlib.redirect_stdout(io.StringIO()):  # DFReader prints its progress
        while (msg := reader.recv_match(type=wanted)) is not None:
            name = msg.get_type()
            if name == "PARM":
                if msg.Name.startswith("COMPASS_") and params.get(msg.Name) != msg.Value:
                    params[msg.Name] = msg.Value
                    param_sets.append(dict(params))
                continue
            instance = _instance_of(msg, name)
            seen.setdefault(name.rstrip("23"), set()).add(instance)
            if name in imu_names and instance == imu_instance:
                imu_t.append(msg.TimeUS)
                imu_rows.append([getattr(msg, f) for f in _IMU_FIELDS])
            elif name in mag_names and instance == compass:
                mag_t.append(msg.TimeUS)
                motor = [getattr(msg, f, 0) for f in ("MOX", "MOY", "MOZ")]
                mag_rows.append([getattr(msg, f) for f in _MAG_FIELDS] + motor)
                versions.append(len(param_sets) - 1)
    _refuse_missing(path, reader, seen, imu_t, mag_t, imu_instance, compass)

    mag_rows = np.array(mag_rows, dtype=float)
    versions = np.array(versions)
    raw = np.empty((len(mag_rows), 3))
    for version in np.unique(versions):
        rows = versions == version
        _, matrix, scale = ardupilot.correction_of(param_sets[version], compass)
        raw[rows] = ardupilot.undo(mag_rows[rows, 0:3], mag_rows[rows, 3:6], matrix, scale, mag_rows[rows, 6:9])
    imu_rows = np.array(imu_rows, dtype=float)
    in_log = any(name.startswith(ardupilot.param_name("DIA", compass)) for name in param_sets[-1])
    metadata = {
        "log": "ardupilot-dataflash", "log_file": path.name, "compass": str(compass), "imu_instance": str(imu_instance),
        "logged_offsets_mG": " ".join(f"{v:g}" for v in mag_rows[-1, 3:6]),
        "compass_params_in_log": "yes" if in_log else "no",
    }
    return merge_streams(imu_t, imu_rows[:, 3:6], imu_rows[:, 0:3], mag_t, raw * MILLIGAUSS_UT, 1e-6, metadata,
                         source=str(path))


def _open(path: Path):
    try:
        from pymavlink import DFReader  # the optional `drones` extra: imported only to read such a log
    except ImportError:
        raise UsageError(f"Reading the ArduPilot log {path} needs pymavlink; install it with "
                         "`pip install 'magcal-board[drones]'`.") from None

    if not path.exists():
        raise RecordingError(path, None, "no such file; check the path")
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            return DFReader.DFReader_binary(str(path), zero_time_base=True)
    except Exception as exc:  # DFReader raises whatever its parsing meets; any of it means "not a log we can read"
        raise RecordingError(path, None, f"cannot be read as an ArduPilot DataFlash log ({exc})") from None


def _instance_names(base: str, instance: int) -> list[str]:
    """The message names that can carry `instance`: IMU with an I field, or IMU2/IMU3 in old logs."""
    return [base] + ([f"{base}{instance}"] if instance > 1 else [])


def _instance_of(msg, name: str) -> int:
    if "I" in msg.get_fieldnames():
        return int(msg.I) + 1
    return int(name[-1]) if name[-1] in "23" else 1


def _refuse_missing(path, reader, seen, imu_t, mag_t, imu_instance, compass):
    if imu_t and mag_t:
        return
    missing = []
    if not imu_t:
        missing.append(f"IMU messages of IMU {imu_instance}")
    if not mag_t:
        missing.append(f"MAG messages of compass {compass}")
    found = [f"{kind} of instance {', '.join(map(str, sorted(inst)))}" for kind, inst in sorted(seen.items())]
    if not found:
        names = sorted(n for i, n in reader.id_to_name.items() if reader.counts[i] and n not in ("FMT", "FMTU"))
        found = [f"only {', '.join(names[:12])}{'...' if len(names) > 12 else ''}" if names else "no messages"]
    raise RecordingError(path, None, f"has no {' and no '.join(missing)}; it holds {'; '.join(found)} "
                                     "(pick another with --imu-instance or --compass)")
