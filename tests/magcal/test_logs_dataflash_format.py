"""The DataFlash binary parser (magcal/logs/dataflash_format.py): exact against pymavlink's DFReader on a real log,
its excerpt and synthetic logs of both layouts; FMT records met mid-log; a cut-off end, damaged bytes, a file of
another kind.

The synthetic logs come from tests/doubles/ardupilot_log.py (ArduPilot's documented layouts); the real ones are
dronekit-la-testdata's log171.bin (shared data, skipped when absent) and its excerpt in fixtures/logs/.
"""

import contextlib
import io
import math
import os

import numpy as np
import pytest

from magcal.errors import RecordingError
from magcal.logs.dataflash_format import FMT_LENGTH, FMT_OF_FMT, looks_like, parse_dataflash, read_dataflash_log
from tests.conftest import REPO
from tests.doubles.ardupilot_log import FORMATS, DataFlashWriter, compass_params, write_dataflash

DFReader = pytest.importorskip("pymavlink.DFReader")

LOG171 = REPO.parent / "shared" / "data" / "logs" / "log171.bin"
EXCERPT = REPO / "fixtures" / "logs" / "log171_excerpt.bin"
COMPARED = ("IMU", "IMU2", "IMU3", "MAG", "MAG2", "MAG3", "PARM", "ATT", "GPS", "CURR", "BAT")


def dfreader_messages(path, names):
    """name -> list of {column: value} as DFReader gives them, in log order."""
    out = {}
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        reader = DFReader.DFReader_binary(str(path))
        while (msg := reader.recv_match(type=list(names))) is not None:
            out.setdefault(msg.get_type(), []).append({c: getattr(msg, c) for c in msg.get_fieldnames()})
    return out


def assert_same(ours, theirs):
    """Every field of every message equal (NaN equal to NaN)."""
    assert set(theirs) <= set(ours.messages), set(theirs) - set(ours.messages)
    for name, rows in theirs.items():
        messages = ours[name]
        assert len(messages) == len(rows), name
        for column in rows[0]:
            values = messages[column]
            for i, row in enumerate(rows):
                mine, expected = values[i], row[column]
                mine = mine.item() if hasattr(mine, "item") else mine
                if isinstance(expected, float) and math.isnan(expected):
                    assert math.isnan(mine), (name, column, i)
                else:
                    assert mine == expected, (name, column, i, mine, expected)


def test_exact_on_the_real_excerpt():
    """Every message of the log171 excerpt (ArduCopter 3.3) equals DFReader's, field by field."""
    ours = read_dataflash_log(EXCERPT)
    names = [n for n, c in ours.counts.items() if c and n != "FMT"]
    assert {"IMU", "IMU2", "MAG", "MAG2", "PARM", "ATT", "GPS", "CURR", "CTUN", "MSG"} <= set(names)
    assert_same(ours, dfreader_messages(EXCERPT, names))
    assert ours.skipped_bytes == ours.trailing_bytes == 0


@pytest.mark.slow
def test_exact_on_log171():
    """The whole real flight: every IMU, MAG, PARM, ATT, GPS, CURR (and BAT) message equals DFReader's."""
    if not LOG171.exists():
        pytest.skip(f"shared data {LOG171} is not present")
    ours = read_dataflash_log(LOG171, COMPARED)
    assert_same(ours, dfreader_messages(LOG171, COMPARED))
    assert sum(read_dataflash_log(LOG171, ()).counts.values()) == 91530  # DFReader's count of every message


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """A short turn written in both layouts with every context message."""
    from magcal.simulation import simulated_recording

    rec = simulated_recording(place="B", seed=4, still_s=0.5, turn_s=4.0, mag_rate_hz=50)
    n = len(rec)
    context = dict(attitude=(np.linspace(-5, 5, n), np.linspace(2, -2, n), np.linspace(0, 359, n)),
                   battery_A=np.linspace(1, 20, n), throttle=np.linspace(0, 0.7, n), gps=(-35.36, 149.16, 584.2),
                   vehicle="ArduCopter V4.5.7 (2a3dc4b7)")
    folder = tmp_path_factory.mktemp("layouts")
    paths = {}
    for layout in ("4.x", "3.3"):
        paths[layout] = folder / f"{layout}.bin"
        write_dataflash(paths[layout], rec.t, rec.accel, rec.gyro, rec.mag, compass_params((10, -20, 30)),
                        layout=layout, repeats=(3, 7), **context)
    return rec, paths


@pytest.mark.parametrize("layout", ["4.x", "3.3"])
def test_exact_on_both_synthetic_layouts(synthetic, layout):
    path = synthetic[1][layout]
    ours = read_dataflash_log(path)
    names = [n for n, c in ours.counts.items() if c and n != "FMT"]
    assert_same(ours, dfreader_messages(path, names))


def test_fmt_records_written_just_before_first_use_are_followed(synthetic):
    """In the 4.x layout each FMT comes just before its type's first message, deep inside the log."""
    imu = read_dataflash_log(synthetic[1]["4.x"], ["IMU"])["IMU"]
    everything = read_dataflash_log(synthetic[1]["4.x"], ["FMT", "IMU", "ATT"])
    fmts = dict(zip(everything["FMT"]["Name"], everything["FMT"].offsets))
    assert fmts["ATT"] > everything["IMU"].offsets[0]  # declared after data of other types
    assert fmts["ATT"] < everything["ATT"].offsets[0]
    assert len(everything["ATT"]) == len(imu) // 5 + (len(imu) % 5 > 0)


def test_units_multipliers_and_instance_field_from_fmtu(synthetic):
    log = read_dataflash_log(synthetic[1]["4.x"], ["MAG"])
    mag = log.formats["MAG"]
    assert mag.instance_field == "I"
    assert mag.units["MagX"] == "Gauss" and mag.multipliers["MagX"] == pytest.approx(1e-3)
    assert mag.units["TimeUS"] == "s" and mag.multipliers["TimeUS"] == pytest.approx(1e-6)
    assert read_dataflash_log(synthetic[1]["3.3"]).formats["MAG"].units == {}  # 3.3 wrote no FMTU


def test_a_cut_off_last_message_is_dropped_and_counted(synthetic, tmp_path):
    data = synthetic[1]["4.x"].read_bytes()
    whole = parse_dataflash(data, ["IMU", "MAG"])
    last = max(whole["IMU"].offsets[-1], whole["MAG"].offsets[-1])
    cut = parse_dataflash(data[:last + 7], ["IMU", "MAG"])
    assert cut.trailing_bytes == 7 and cut.skipped_bytes == 0
    assert len(cut["IMU"]) + len(cut["MAG"]) == len(whole["IMU"]) + len(whole["MAG"]) - 1
    assert np.array_equal(cut["IMU"]["GyrX"], whole["IMU"]["GyrX"][:len(cut["IMU"])])


def test_damaged_bytes_are_skipped_and_the_rest_read_exactly(synthetic):
    """Garbage inserted mid-log (with a false header of a known type in it) and a message with lost bytes: the
    damaged messages are dropped, the reader resynchronises, and every other message is read as before."""
    data = bytearray(synthetic[1]["4.x"].read_bytes())
    whole = parse_dataflash(bytes(data), ["IMU"])
    a, b = int(whole["IMU"].offsets[100]), int(whole["IMU"].offsets[300])
    junk = b"\x00\xff" * 20 + bytes([0xA3, 0x95, FORMATS["IMU"][0]]) + b"\x11" * 9  # a false IMU header
    damaged = bytes(data[:a]) + junk + bytes(data[a:b + 5]) + bytes(data[b + 9:])  # 4 bytes lost in IMU 300
    log = parse_dataflash(damaged, ["IMU"])
    assert log.resyncs == 2 and log.skipped_bytes >= len(junk)
    kept = np.delete(whole["IMU"]["GyrX"], 300)
    assert np.array_equal(log["IMU"]["GyrX"], kept)
    assert np.array_equal(log["IMU"]["TimeUS"], np.delete(whole["IMU"]["TimeUS"], 300))


def test_a_block_of_zeros_inside_the_log(synthetic):
    """The message before the block cannot be told from a damaged one (its successor fails), so it goes too."""
    data = synthetic[1]["3.3"].read_bytes()
    whole = parse_dataflash(data, ["MAG", "IMU"])
    at = int(whole["MAG"].offsets[20])
    before = int(whole["IMU"].offsets[whole["IMU"].offsets < at][-1])
    assert at - before == whole.formats["IMU"].length  # an IMU message just before the MAG
    log = parse_dataflash(data[:at] + bytes(4096) + data[at:], ["MAG", "IMU"])
    assert np.array_equal(log["MAG"]["MagX"], whole["MAG"]["MagX"])
    assert np.array_equal(log["IMU"]["GyrX"], whole["IMU"]["GyrX"][whole["IMU"].offsets != before])
    assert log.skipped_bytes == 4096 + whole.formats["IMU"].length and log.resyncs == 1


def test_a_type_redefined_mid_log_is_read_in_both_forms():
    """Two logs joined, the second from firmware whose MAG has one more field: both halves are read, with the
    columns they share."""
    first = DataFlashWriter(("MAG",), formats={"FMT": FORMATS["FMT"], "MAG": (131, "Qhhh", "TimeUS,MagX,MagY,MagZ")})
    first.add("MAG", 1000, 1, 2, 3)
    second = DataFlashWriter(("MAG",), formats={"FMT": FORMATS["FMT"],
                                                "MAG": (131, "QhhhB", "TimeUS,MagX,MagY,MagZ,Health")})
    second.add("MAG", 2000, 4, 5, 6, 1)
    log = parse_dataflash(first.to_bytes() + second.to_bytes())
    assert log["MAG"]["MagX"].tolist() == [1, 4] and "Health" not in log["MAG"]


def test_other_files_are_refused_from_their_first_bytes(tmp_path):
    """Bounded work: a 2 GB file of another kind (sparse here) is refused from its first bytes, never read whole."""
    big = tmp_path / "big.bin"
    with open(big, "wb") as out:
        out.write(b"ULog\x01\x12\x35" + bytes(100))
        out.truncate(2 << 30)
    with pytest.raises(RecordingError, match=r"big.bin: is not an ArduPilot DataFlash log: it looks like a PX4 ULog"):
        read_dataflash_log(big)
    os.remove(big)


@pytest.mark.parametrize("head, what", [
    (b"", "the file is empty"),
    (b"t,ax,ay,az\n0,1,2,3\n", "text (a CSV file?)"),
    (b"FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns\n", "an ArduPilot text log"),
    (b"#ROSBAG V2.0\n", "a ROS 1 bag"),
    (bytes(8) + b"\xfe\x1c\x00\x01\x01\x1e", "a MAVLink telemetry log"),
    (b"\xa3\x95\x81" + bytes(40), "starts like a DataFlash record but not with the FMT record"),
    (bytes(range(200, 256)) * 3, "binary data of another kind (it starts c8 c9 ca"),
])
def test_what_a_file_looks_like(head, what):
    assert what in looks_like(head)
    with pytest.raises(RecordingError, match="is not an ArduPilot DataFlash log"):
        parse_dataflash(head)


def test_the_log_start_and_a_junk_prefix(synthetic):
    data = synthetic[1]["3.3"].read_bytes()
    assert data.startswith(FMT_OF_FMT)
    log = parse_dataflash(b"\x00" * 17 + data, ["IMU"])
    assert log.skipped_bytes == 17 and len(log["IMU"]) == len(parse_dataflash(data, ["IMU"])["IMU"])


def test_the_vectorised_walk_is_the_walk_in_order(synthetic):
    """The fast walk (numpy) and the walk in log order accept the same messages and count the same damage, on a
    clean log and on damaged ones; where the one length table cannot hold it declines."""
    from magcal.logs import dataflash_format as f

    data = synthetic[1]["4.x"].read_bytes()
    imu = parse_dataflash(data, ["IMU"])["IMU"].offsets
    a, b = int(imu[50]), int(imu[400])
    unknown = DataFlashWriter(("X",), formats={"FMT": FORMATS["FMT"], "X": (140, "Qf", "TimeUS,V")})
    unknown.add("X", 5, 1.5)
    odd = unknown.to_bytes().replace(b"Qf\0", b"Qy\0")  # a format character this reader does not know
    variants = [data, data[:-9], b"\x07" * 5 + data, data[:a] + bytes(333) + data[a:], odd + data[FMT_LENGTH:],
                data[:a] + b"\xa3\x95\x82\x00\xa3\x95" + data[a + 3:b] + data[b + 11:],
                data[:b] + bytes([0xA3, 0x95, FORMATS["IMU"][0]]) + b"\x11" * 9 + data[b:]]
    for variant in variants:
        start = variant.find(FMT_OF_FMT)
        fast, ordered = f._walk_fast(variant, start, lambda _: None), f._walk(variant, start, lambda _: None)
        assert fast is not None
        assert np.array_equal(fast.positions, ordered.positions)
        assert (fast.skipped, fast.resyncs, fast.trailing) == (ordered.skipped, ordered.resyncs, ordered.trailing)
        assert [(p, x.name) for p, x in fast.definitions] == [(p, x.name) for p, x in ordered.definitions]
    odd_log = parse_dataflash(odd + data[FMT_LENGTH:])
    assert odd_log.counts["X"] == 1 and odd_log["X"].columns == {} and odd_log.skipped_bytes == 0
    first = DataFlashWriter(("MAG",), formats={"FMT": FORMATS["FMT"], "MAG": (131, "Qh", "TimeUS,MagX")})
    second = DataFlashWriter(("MAG",), formats={"FMT": FORMATS["FMT"], "MAG": (131, "Qhh", "TimeUS,MagX,MagY")})
    assert f._walk_fast(first.to_bytes() + second.to_bytes(), 0, lambda _: None) is None


def test_every_format_character_as_dfreader_reads_it(tmp_path):
    """Messages with every format character ArduPilot declares (LogStructure.h, and DFReader's g, float16): the
    same values as DFReader's, the 0.01 and 1e-7 scalings applied the same way."""
    import struct

    messages = {  # name: (type, format, struct packing, values); a format holds at most 16 characters
        "EVR1": (150, "abBhHiIfdgnN", "<64sbBhHiIfde4s16s",
                 (struct.pack("<32h", *range(-16, 16)), -7, 250, -30000, 60000, -2_000_000_000, 4_000_000_000, 1.25,
                  -2.5e100, 0.333, b"NAME", b"sixteen chars!!!")),
        "EVR2": (151, "ZcCeELMqQ", "<64shHiIiBqQ",
                 (b"a message\0junk after the NUL", -12345, 54321, -123456789, 3_000_000_000, -353632621, 77,
                  -(2 ** 60), 2 ** 63 + 5)),
    }
    log = DataFlashWriter(())
    for name, (type_id, fmt, packing, values) in messages.items():
        body = struct.pack(packing, *values)
        columns = ",".join(f"F{c}{i}" for i, c in enumerate(fmt)).encode()
        log.chunks.append(b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", type_id, 3 + len(body), name.encode(),
                                                         fmt.encode(), columns))
        log.chunks.append(b"\xa3\x95" + bytes([type_id]) + body)
    path = tmp_path / "every.bin"
    path.write_bytes(log.to_bytes())
    ours = read_dataflash_log(path)
    theirs = dfreader_messages(path, list(messages))
    assert set(theirs) == set(messages)
    for name, rows in theirs.items():
        for column, expected in rows[0].items():
            mine = ours[name][column][0]
            if column.startswith("Fa"):
                assert list(mine) == list(expected)
            else:
                assert (mine.item() if hasattr(mine, "item") else mine) == expected, column
    assert ours["EVR2"]["FL5"][0] == pytest.approx(-35.3632621) and ours["EVR2"]["Fc1"][0] == pytest.approx(-123.45)
    assert ours["EVR2"]["FZ0"][0] == "a message"


def test_randomly_damaged_real_logs_never_crash(tmp_path):
    """The real excerpt with bytes flipped, dropped and inserted at random: both walks agree, and the reader gives
    a recording or one RecordingError, never another exception."""
    from magcal.logs import dataflash_format as f
    from magcal.recording import read_recording

    clean = EXCERPT.read_bytes()
    total = sum(parse_dataflash(clean).counts.values())
    rng = np.random.default_rng(7)
    for trial in range(12):
        data = bytearray(clean)
        for _ in range(int(rng.integers(1, 6))):
            at = int(rng.integers(100, len(data) - 100))
            kind = trial % 3
            if kind == 0:
                data[at] ^= int(rng.integers(1, 256))
            elif kind == 1:
                del data[at:at + int(rng.integers(1, 40))]
            else:
                data[at:at] = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
        data = bytes(data)
        fast, ordered = f._walk_fast(data, 0, lambda _: None), f._walk(data, 0, lambda _: None)
        if fast is not None:
            assert np.array_equal(fast.positions, ordered.positions) and fast.skipped == ordered.skipped
        parsed = parse_dataflash(data)
        assert sum(parsed.counts.values()) > 0.95 * total
        path = tmp_path / f"damaged{trial}.bin"
        path.write_bytes(data)
        try:
            read_recording(path)
        except RecordingError:
            pass
