"""Logs that other tools write, read as magcal recordings (docs/design.md, "Other inputs").

They sit beside magcal/recording.py, whose `read_recording` hands a path here when its content says it is a log
rather than a recording CSV. The kind is told by content, never by file name (a renamed or suffix-less log is
common: ground stations number them, people mail them as .dat): the first few kilobytes are enough for every
format, so recognising a file costs the same for 1 kB and 1 GB. Each format is read with the library its
ecosystem keeps (pymavlink for MAVLink telemetry logs, pyulog for PX4 ULog, rosbags for ROS 1 and
ROS 2 bags), except DataFlash: its FMT records describe every message, and a numpy walk over them
(magcal/logs/dataflash_format.py) reads it 30-50 times faster than pymavlink's DFReader, which it is tested against.
"""

from __future__ import annotations

from pathlib import Path

from magcal.errors import RecordingError, UsageError
from magcal.logs.checks import check_field_magnitude, check_imu_rate
from magcal.logs.dataflash import read_dataflash
from magcal.logs.rosbag import read_rosbag
from magcal.logs.sniff import describe_unknown, looks_like_tlog
from magcal.logs.tlog import read_tlog
from magcal.logs.ulog import read_ulog

# Kinds of log, by what identifies them.
DATAFLASH = "dataflash"
ULOG = "ulog"
ROSBAG1 = "rosbag1"
ROSBAG = "rosbag2"
TLOG = "tlog"
UNKNOWN = "unknown"  # neither a log nor text: refused with a sentence saying what it looks like

NAMES = {DATAFLASH: "an ArduPilot DataFlash log", ULOG: "a PX4 ULog", ROSBAG1: "a ROS 1 bag",
         ROSBAG: "a ROS 2 bag", TLOG: "a MAVLink telemetry log", None: "a recording CSV"}

# DataFlash: every record starts A3 95 (the first is normally the FMT record, id 0x80, describing FMT itself; a log
# cut at its start is still handed to the DataFlash reader, which says what it finds).
# ULog: "ULog" then 01 12 35 and a version byte (pyulog's ULog.HEADER_BYTES). ROS 1: the bag format 2.0 line.
_MAGIC = ((b"\xa3\x95", DATAFLASH), (b"ULog\x01\x125", ULOG), (b"#ROSBAG V2.0", ROSBAG1),
          (b"\x89MCAP", ROSBAG), (b"SQLite format 3\x00", ROSBAG))
_HEAD_BYTES = 4096

# Options that only some kinds of log take.
OPTION_KINDS = {"imu_topic": (ROSBAG, ROSBAG1), "mag_topic": (ROSBAG, ROSBAG1), "axes": (ROSBAG, ROSBAG1),
                "compass": (DATAFLASH, ULOG, TLOG), "imu_instance": (DATAFLASH,),
}
# Options every input takes (the command's own flags, passed on to the reader).
GENERAL_OPTIONS = ("allow_constant_field", "for_fit")


def log_kind(path) -> str | None:
    """The kind of log `path` holds by its content: DATAFLASH, ULOG, ROSBAG1, ROSBAG (a ROS 2 bag folder, .db3 or
    .mcap), TLOG; None for text (a recording CSV, or a path that cannot be read, which the CSV reader names);
    UNKNOWN for a file that is none of these."""
    path = Path(path)
    if path.is_dir():
        return ROSBAG if (path / "metadata.yaml").exists() else None
    try:
        with open(path, "rb") as handle:
            head = handle.read(_HEAD_BYTES)
    except OSError:
        return None
    kind = next((k for magic, k in _MAGIC if head.startswith(magic)), None)
    if kind:
        return kind
    if looks_like_tlog(head):
        return TLOG
    return None if describe_unknown(head) is None else UNKNOWN


def read_log(path, kind: str, imu_topic=None, mag_topic=None, compass=None, imu_instance=None, axes=None,
             allow_constant_field=False, for_fit=False) -> dict:
    """The recording a log holds, as magcal.recording.Recording's keyword arguments; options that do not belong
    to this kind of log are a usage error. `allow_constant_field` (a command's --force) keeps a normalised
    magnetometer with a warning in the metadata; `for_fit` refuses an IMU too slow to fit (checks.check_imu_rate),
    which `convert` still writes."""
    fields = _read_kind(path, kind, imu_topic, mag_topic, compass, imu_instance, axes)
    meta = fields["metadata"]
    what = f"topic {meta['mag_topic']}" if "mag_topic" in meta else "the magnetometer"
    check_field_magnitude(path, fields["mag"], meta, allow_constant_field, what)
    if for_fit:
        check_imu_rate(path, fields)
    return fields


def _read_kind(path, kind, imu_topic, mag_topic, compass, imu_instance, axes) -> dict:
    given = {"imu_topic": imu_topic, "mag_topic": mag_topic, "compass": compass, "imu_instance": imu_instance,
             "axes": axes}
    refuse_foreign_options(path, kind, given)
    if kind == UNKNOWN:
        with open(path, "rb") as handle:
            what = describe_unknown(handle.read(_HEAD_BYTES))
        raise RecordingError(path, None, f"is not a log or recording magcal reads: it {what}")
    if kind == DATAFLASH:
        return read_dataflash(path, compass=compass or 1, imu_instance=imu_instance or 1)
    if kind == ULOG:
        return read_ulog(path, compass=compass or 1)
    if kind == TLOG:
        return read_tlog(path, compass=compass or 1)
    return read_rosbag(path, imu_topic=imu_topic, mag_topic=mag_topic, axes=axes)


def refuse_foreign_options(path, kind, given: dict) -> None:
    """A topic option on a DataFlash log (or an instance on a bag, or either on a CSV) would be silently ignored."""
    for name, value in given.items():
        if name in GENERAL_OPTIONS:
            continue
        if value is not None and kind not in OPTION_KINDS[name]:
            kinds = OPTION_KINDS[name]
            names = [NAMES[k].split(" ", 1)[1] + "s" for k in kinds]
            what = "ROS bags" if set(kinds) == {ROSBAG, ROSBAG1} else \
                " and ".join([", ".join(names[:-1]), names[-1]] if len(names) > 1 else names)
            raise UsageError(f"--{name.replace('_', '-')} applies to {what} only, and {path} is "
                             f"{NAMES.get(kind, 'none of these')}; leave it out.")


def refuse_log_as_device(address: str) -> None:
    """`mavlink://flight.tlog` (or any log file given as a device address) would be opened by pymavlink as if it
    were a live vehicle, replaying the log as a board; a log is fitted, not calibrated live."""
    text = str(address).strip()
    scheme, sep, target = text.partition("://")
    if not sep or scheme.lower() != "mavlink":
        return
    target = target.split("?", 1)[0]
    for candidate in (target, target[len("file:"):] if target.startswith("file:") else None):
        if not candidate:
            continue
        path = Path(candidate)
        if path.is_file():  # a serial port is a character device, not a regular file
            kind = log_kind(path)
            what = NAMES.get(kind, "a file") if kind != UNKNOWN else "a file"
            if kind is None:
                what = "a file, not a link to a vehicle"
            raise UsageError(f"{path.name} is {what}; fit it with `magcal fit {candidate}` (a mavlink:// address "
                             "names a live link: a serial port, udp: or tcp:).")
