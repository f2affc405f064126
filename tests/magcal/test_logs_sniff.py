"""Recognising logs by content (magcal/logs/__init__.py log_kind, magcal/logs/sniff.py): every format whatever its
file name, and a sentence naming what any other file looks like."""

from __future__ import annotations

import struct
import zipfile

import pytest

pytest.importorskip("pymavlink")

from magcal.errors import RecordingError, UsageError  # noqa: E402
from magcal.logs import (DATAFLASH, ROSBAG, ROSBAG1, TLOG, ULOG, UNKNOWN, log_kind,  # noqa: E402
                         refuse_log_as_device)
from magcal.recording import read_recording  # noqa: E402
from tests.doubles.mavlink_tlog import mavlink  # noqa: E402

REPO_ULOG = "fixtures/logs/px4_sample_excerpt.ulg"


def _tlog_bytes(version=2, records=4):
    mav = mavlink(version)
    frame = mav.heartbeat_encode(2, 3, 81, 0, 4, 3).pack(mav)
    return b"".join(struct.pack(">Q", 1_765_000_000_000_000 + i) + frame for i in range(records))


@pytest.mark.parametrize("head, kind", [
    (b"\xa3\x95\x80\x80\x59FMT\x00", DATAFLASH),
    (b"ULog\x01\x125\x01" + b"\x00" * 8, ULOG),
    (b"#ROSBAG V2.0\n" + b"\x00" * 8, ROSBAG1),
    (b"\x89MCAP0\r\n" + b"\x00" * 8, ROSBAG),
    (b"SQLite format 3\x00" + b"\x00" * 8, ROSBAG),
])
def test_each_format_is_known_by_its_first_bytes_under_any_name(tmp_path, head, kind):
    for name in ("flight.csv", "log", "data.txt"):
        path = tmp_path / name
        path.write_bytes(head)
        assert log_kind(path) == kind


@pytest.mark.parametrize("version", [1, 2])
def test_a_tlog_is_known_by_its_records_chaining(tmp_path, version):
    path = tmp_path / "00000042.BIN"  # a tlog named like a DataFlash log is still a tlog
    path.write_bytes(_tlog_bytes(version))
    assert log_kind(path) == TLOG
    one = tmp_path / "one"
    one.write_bytes(_tlog_bytes(version, records=1))
    assert log_kind(one) == TLOG


def test_bytes_that_only_start_like_a_tlog_are_not_one(tmp_path):
    data = bytearray(_tlog_bytes(2))
    data[8 + 12 + 9 + 8] = 0x00  # the second record's frame marker
    path = tmp_path / "x"
    path.write_bytes(bytes(data))
    assert log_kind(path) == UNKNOWN


def test_a_ros2_bag_folder_and_a_csv(tmp_path):
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    assert log_kind(tmp_path / "bag") == ROSBAG
    csv = tmp_path / "turn.bin"
    csv.write_text("t,ax,ay,az,gx,gy,gz,mx,my,mz\n0,0,0,-9.8,0,0,0,20,0,40\n")
    assert log_kind(csv) is None
    assert len(read_recording(csv)) == 1


def _zip(path):
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("log.bin", b"\xa3\x95\x80")
    return path.read_bytes()


@pytest.mark.parametrize("make, phrase", [
    (lambda p: b"", "is empty"),
    (_zip, "looks like a ZIP archive"),
    (lambda p: b"\x1f\x8b\x08\x00" + b"\x00" * 20, "gzip"),
    (lambda p: b"\x7fELF\x02\x01\x01" + b"\x00" * 40, "ELF executable or firmware image"),
    (lambda p: b"\x89PNG\r\n\x1a\n" + b"\x00" * 20, "looks like a PNG image"),
    (lambda p: b"\xff\xd8\xff\xe0" + b"\x00" * 20, "JPEG"),
    (lambda p: "t,ax,ay,az,gx,gy,gz,mx,my,mz\n".encode("utf-16"), "UTF-16 text"),
    (lambda p: "t,ax,ay\n".encode("utf-16-le"), "UTF-16 text"),
    (lambda p: bytes(range(256)) * 4, "binary data of no format magcal knows"),
    (lambda p: b"FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns\n", "exported as text"),
    (lambda p: b":10010000214601360121470136007EFE09D2190140\n:00000001FF\n", "Intel HEX"),
    (lambda p: b'{"board_id": 9, "image": "eJzs..."}', "firmware file"),
    (lambda p: b"ULog\x01\x12\x36", "PX4 ULog of a format version"),
])
def test_anything_else_is_one_sentence_saying_what_it_looks_like(tmp_path, run_cli, make, phrase):
    path = tmp_path / "flight.bin"
    path.write_bytes(make(path))
    with pytest.raises(RecordingError, match=phrase):
        read_recording(path)
    result = run_cli("fit", path)
    assert result.exit_code == 2
    assert phrase in result.stderr and "Traceback" not in result.output
    assert result.stderr.count("\n") == 1


def test_a_huge_file_is_recognised_from_its_head_only(tmp_path):
    path = tmp_path / "big"
    with open(path, "wb") as out:
        out.write(b"\x7fELF" + b"\x00" * 1000)
        out.seek(2 * 1024 ** 3)  # a 2 GB sparse file: reading it whole would take long and fill memory
        out.write(b"\x00")
    assert log_kind(path) == UNKNOWN


def test_a_log_given_as_a_mavlink_address_is_refused_with_the_command_to_use(tmp_path, run_cli):
    path = tmp_path / "flight.tlog"
    path.write_bytes(_tlog_bytes(2))
    with pytest.raises(UsageError, match=r"flight.tlog is a MAVLink telemetry log; fit it with `magcal fit "):
        refuse_log_as_device(f"mavlink://{path}")
    result = run_cli("stream", f"mavlink://{path}", "--duration", "1")
    assert result.exit_code == 2
    assert "is a MAVLink telemetry log; fit it with `magcal fit" in result.stderr
    refuse_log_as_device("mavlink://udp:0.0.0.0:14550")  # links are left alone
    refuse_log_as_device("mavlink:///dev/ttyACM0?baud=115200")
    refuse_log_as_device(f"serial://{path}")
