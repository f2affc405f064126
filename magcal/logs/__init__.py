"""Logs that other tools write, read as magcal recordings (docs/design.md, "Other inputs").

They sit beside magcal/recording.py, whose `read_recording` hands a path here when its suffix or its first bytes
say it is a log rather than a recording CSV. Each format is read with the library its ecosystem keeps (pymavlink
for ArduPilot DataFlash, rosbags for ROS 2 bags); nothing here parses those formats by hand.
"""

from __future__ import annotations

from pathlib import Path

from magcal.errors import RecordingError, UsageError
from magcal.logs.dataflash import read_dataflash
from magcal.logs.rosbag import read_rosbag

# Kinds of log, by what identifies them.
DATAFLASH = "dataflash"
ROSBAG = "rosbag2"

_SUFFIXES = {".bin": DATAFLASH, ".mcap": ROSBAG, ".db3": ROSBAG}
_MAGIC = ((b"\xa3\x95", DATAFLASH), (b"\x89MCAP", ROSBAG), (b"SQLite format 3\x00", ROSBAG))

# Options that only a log reader takes, with the kind of log each belongs to.
OPTION_KINDS = {"imu_topic": ROSBAG, "mag_topic": ROSBAG, "compass": DATAFLASH, "imu_instance": DATAFLASH}


def log_kind(path) -> str | None:
    """DATAFLASH or ROSBAG when `path` is such a log, else None (a recording CSV, or nothing readable)."""
    path = Path(path)
    if path.is_dir():
        return ROSBAG if (path / "metadata.yaml").exists() else None
    kind = _SUFFIXES.get(path.suffix.lower())
    if kind:
        return kind
    try:
        with open(path, "rb") as handle:
            head = handle.read(16)
    except OSError:
        return None
    return next((k for magic, k in _MAGIC if head.startswith(magic)), None)


def read_log(path, kind: str, imu_topic=None, mag_topic=None, compass=None, imu_instance=None) -> dict:
    """The recording a log holds, as magcal.recording.Recording's keyword arguments; options that do not belong
    to this kind of log are a usage error."""
    given = {"imu_topic": imu_topic, "mag_topic": mag_topic, "compass": compass, "imu_instance": imu_instance}
    refuse_foreign_options(path, kind, given)
    _check_first_bytes(path, kind)
    if kind == DATAFLASH:
        return read_dataflash(path, compass=compass or 1, imu_instance=imu_instance or 1)
    return read_rosbag(path, imu_topic=imu_topic, mag_topic=mag_topic)


def _check_first_bytes(path, kind) -> None:
    """A file named like a log but not one (a firmware image called .bin, a CSV called .mcap) is refused by its
    first bytes, before a reader scans it: pymavlink would search a whole non-DataFlash file byte by byte for a
    message header, printing a line for each byte it skips. Every DataFlash log starts with a FMT message (header
    bytes A3 95, ArduPilot's LogStructure.h HEAD_BYTE1/2); an MCAP file with its magic (\\x89MCAP); a ROS 2 .db3
    is an SQLite file."""
    path = Path(path)
    if path.is_dir():
        return
    try:
        with open(path, "rb") as handle:
            head = handle.read(16)
    except OSError:
        return  # the reader says what is wrong with the path
    expected = [magic for magic, k in _MAGIC if k == kind]
    if kind == ROSBAG:
        expected = [magic for magic in expected if (magic == b"\x89MCAP") == (path.suffix.lower() == ".mcap")]
    if expected and not any(head.startswith(magic) for magic in expected):
        what = {DATAFLASH: "an ArduPilot DataFlash log", ROSBAG: "a ROS 2 bag"}[kind]
        raise RecordingError(path, None, f"is named like {what} but does not start like one (its first bytes are "
                             f"{head[:4].hex(' ') or 'none: it is empty'}); check that it is the log itself")


def refuse_foreign_options(path, kind, given: dict) -> None:
    """A topic option on a DataFlash log (or an instance on a bag, or either on a CSV) would be silently ignored."""
    for name, value in given.items():
        if value is not None and OPTION_KINDS[name] != kind:
            what = {DATAFLASH: "ArduPilot DataFlash logs", ROSBAG: "ROS 2 bags"}[OPTION_KINDS[name]]
            raise UsageError(f"--{name.replace('_', '-')} applies to {what} only, and {path} is "
                             f"{'a recording CSV' if kind is None else 'not one'}; leave it out.")
