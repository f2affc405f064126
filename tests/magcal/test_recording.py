"""The recording CSV: strict reading with line-numbered errors, round trips, crash-safe streaming writes."""

import math
import subprocess
import sys

import numpy as np
import pytest

from magcal.errors import RecordingError
from magcal.recording import REQUIRED, Recording, RecordingWriter, parse_recording, read_recording, write_recording

HEADER = ",".join(REQUIRED)
ROW = "0.00,0.1,0.2,-9.8,0.01,0.02,0.03,20,-5,40"


def refused(text):
    with pytest.raises(RecordingError) as info:
        parse_recording(text, source="rec.csv")
    return str(info.value)


def test_reads_required_extra_and_metadata():
    rec = parse_recording(
        "# place: B\n# note: a: b\n" + HEADER + ",heading_true\n"
        + ROW + ",90\n" + "0.01,0.1,0.2,-9.8,0.01,0.02,0.03,,,,\n" + "0.02,0,0,-9.81,0,0,0,1,2,3,91.5\n"
    )
    assert rec.metadata == {"place": "B", "note": "a: b"}
    assert len(rec) == 3
    np.testing.assert_allclose(rec.accel[0], [0.1, 0.2, -9.8])
    np.testing.assert_allclose(rec.gyro[0], [0.01, 0.02, 0.03])
    assert rec.has_mag.tolist() == [True, False, True]
    np.testing.assert_allclose(rec.mag[2], [1, 2, 3])
    assert math.isnan(rec.extra["heading_true"][1]) and rec.extra["heading_true"][2] == 91.5


def test_runs_of_empty_cells_of_every_length_become_nan():
    # the reader fills the usual run of three empty cells in one pass and any other run in two: runs of 1 to 6
    header = HEADER + ",e1,e2,e3"
    rows = {"0,0,0,-9.8,0,0,0,1,2,3,4,5,6": [],
            "1,0,0,-9.8,0,0,0,1,2,3,,5,6": [3],
            "2,0,0,-9.8,0,0,0,1,2,3,,,6": [3, 4],
            "3,0,0,-9.8,0,0,0,1,2,3,,,": [3, 4, 5],
            "4,0,0,-9.8,0,0,0,,,,4,5,6": [0, 1, 2],
            "5,0,0,-9.8,0,0,0,,,,,5,6": [0, 1, 2, 3],
            "6,0,0,-9.8,0,0,0,,,,,,": [0, 1, 2, 3, 4, 5]}
    rec = parse_recording(header + "\n" + "\n".join(rows) + "\n")
    table = np.column_stack([rec.mag, rec.extra["e1"], rec.extra["e2"], rec.extra["e3"]])
    for k, empty in enumerate(rows.values()):
        assert np.flatnonzero(np.isnan(table[k])).tolist() == empty, k


def test_columns_in_any_order_and_text_extras_kept():
    header = "mx,my,mz,label,t,ax,ay,az,gx,gy,gz"
    rec = parse_recording(header + "\n1,2,3,hello,0,0,0,-9.8,0,0,0\n,,,,0.5,0,0,-9.8,0,0,0\n")
    np.testing.assert_allclose(rec.mag[0], [1, 2, 3])
    assert rec.t.tolist() == [0, 0.5]
    assert rec.extra["label"].tolist() == ["hello", ""]


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("", None, "empty"),
        ("# only: metadata\n", None, "empty"),
        (HEADER + "\n", None, "no data rows"),
        ("t,ax,ay,az,gx,gy,gz,mx,my\n" + ROW[:-3] + "\n", 1, "missing required column(s) mz"),
        (HEADER + ",t\n" + ROW + ",1\n", 1, "more than once"),
        (HEADER + "\n" + ROW + "\n0.01,0.1,abc,-9.8,0,0,0,1,2,3\n", 3, "column ay is not a number: 'abc'"),
        (HEADER + "\n" + ROW + "\n0.00,0.1,0.2,-9.8,0,0,0,1,2,3\n", 3, "time does not increase"),
        (HEADER + "\n" + ROW + "\n# comment\n0.5,0.1,0.2,-9.8,0,0,0,1,2,3\n0.4,0,0,-9.8,0,0,0,1,2,3\n", 5,
         "time does not increase"),
        (HEADER + "\n" + ROW + "\n0.01,nan,0.2,-9.8,0,0,0,1,2,3\n", 3, "column ax is nan"),
        (HEADER + "\n" + ROW + "\n0.01,0.1,0.2,-9.8,0,0,0,inf,2,3\n", 3, "column mx is inf"),
        (HEADER + "\n" + ROW + "\n0.01,0.1,0.2,-9.8,0,0,0,-inf,2,3\n", 3, "column mx is inf"),
        (HEADER + "\n" + ROW + "\n0.01,0.1,0.2,-9.8,0,0,0,1,,3\n", 3, "only some of mx,my,mz"),
        (HEADER + "\n" + ROW + "\n0.01,,0.2,-9.8,0,0,0,1,2,3\n", 3, "column ax is empty"),
        (HEADER + "\n" + ROW + "\n0.01,0.2,-9.8,0,0,0,1,2,3\n", 3, "has 9 cells, the header has 10"),
    ],
)
def test_bad_files_are_refused_with_line_and_problem(text, line, words):
    message = refused(text)
    assert message.startswith("rec.csv" + (f" line {line}:" if line else ":"))
    assert words in message


def test_truncated_file_last_line_cut_mid_row_is_refused():
    rows = [f"{i / 100:.2f},0,0,-9.8,0,0,0,1,2,3" for i in range(5)]
    text = HEADER + "\n" + "\n".join(rows) + "\n" + "0.05,0,0,-9"
    assert "line 7: has 4 cells" in refused(text)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        read_recording(tmp_path / "nope.csv")
    with pytest.raises(RecordingError, match="is a directory"):
        read_recording(tmp_path)


def test_crlf_line_endings():
    rec = parse_recording((HEADER + "\r\n" + ROW + "\r\n0.01,0,0,-9.8,0,0,0,,,\r\n"))
    assert rec.has_mag.tolist() == [True, False]


def test_round_trip_keeps_values_metadata_extras(tmp_path):
    rng = np.random.default_rng(3)
    n = 50
    mag = rng.normal(size=(n, 3)) * 30
    mag[::3] = np.nan
    rec = Recording(
        t=np.cumsum(rng.uniform(0.001, 0.02, n)) + 1000.0,
        accel=rng.normal(size=(n, 3)), gyro=rng.normal(size=(n, 3)), mag=mag,
        extra={"heading_true": rng.uniform(0, 360, n)}, metadata={"place": "C", "seed": "4"},
    )
    path = tmp_path / "r.csv"
    write_recording(path, rec)
    back = read_recording(path)
    assert back.metadata == rec.metadata
    np.testing.assert_allclose(back.t, rec.t, rtol=0, atol=1e-6)
    np.testing.assert_allclose(back.accel, rec.accel, rtol=1e-6)
    np.testing.assert_allclose(back.mag, rec.mag, rtol=1e-6)  # NaN rows compare equal
    np.testing.assert_allclose(back.extra["heading_true"], rec.extra["heading_true"], rtol=1e-6)


def test_streaming_writer_survives_a_crash(tmp_path):
    """A process killed mid-recording leaves every row written more than a flush interval ago on disk."""
    path = tmp_path / "crash.csv"
    script = f"""
import os, time
from magcal.recording import RecordingWriter
w = RecordingWriter({str(path)!r}, metadata={{"board": "test"}}, flush_s=0.05)
for i in range(20):
    w.write_row(i * 0.01, (0, 0, -9.81), (0, 0, 0), (20, 0, 40) if i % 2 else None)
time.sleep(0.2)
w.write_row(0.2, (0, 0, -9.81), (0, 0, 0), (20, 0, 40))
os._exit(9)  # no close, no flush: as if the program crashed
"""
    proc = subprocess.run([sys.executable, "-c", script])
    assert proc.returncode == 9
    rec = read_recording(path)
    assert len(rec) >= 20 and rec.metadata == {"board": "test"}
    assert rec.has_mag[:20].tolist() == [bool(i % 2) for i in range(20)]


def test_writer_rejects_nothing_silently_and_reads_back_nan_as_empty(tmp_path):
    path = tmp_path / "w.csv"
    with RecordingWriter(path, extra_columns=["heading_true"]) as w:
        w.write_row(0.0, (0, 0, -9.81), (0, 0, 0), (float("nan"),) * 3, heading_true=10.0)
        w.write_row(0.1, (0, 0, -9.81), (0, 0, 0), (1, 2, 3))
    lines = path.read_text().splitlines()
    assert lines[1] == "0,0,0,-9.81,0,0,0,,,,10"
    assert lines[2] == "0.1,0,0,-9.81,0,0,0,1,2,3,"


def test_reads_real_broad_excerpt(broad_file):
    rec = read_recording(broad_file("broad_36_attached_magnet.csv"))
    assert len(rec) == 7619
    assert "heading_true" in rec.extra
    assert abs(rec.rate_hz - 95.238) < 0.01
    still = rec.t < 5
    np.testing.assert_allclose(np.linalg.norm(rec.accel[still], axis=1).mean(), 9.81, atol=0.1)


def _long_text(rows=30_000, bad_row=None, bad_cell="abc"):
    lines = ["# place: A", HEADER + ",label"]
    for i in range(rows):
        mag = f"{20 + i % 7},-5,40" if i % 2 == 0 else ",,"
        ay = bad_cell if i == bad_row else "0.2"
        lines.append(f"{i * 0.01:.2f},0.1,{ay},-9.8,0.01,0.02,0.03,{mag},l{i % 3}")
    return "\n".join(lines) + "\n"


def test_a_long_file_is_read_in_place_like_the_same_text(tmp_path):
    text = _long_text()
    assert len(text) > 1 << 20  # longer than the head the reader looks at before it maps the file
    path = tmp_path / "long.csv"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    from_file, from_text = read_recording(path), parse_recording(text)
    for name in ("t", "ax", "ay", "mx", "mz"):
        np.testing.assert_array_equal(from_file.column(name), from_text.column(name))
    assert from_file.metadata == {"place": "A"} and from_file.extra["label"][:3].tolist() == ["l0", "l1", "l2"]
    from_file.t[0] = -1.0  # the arrays are numpy's own, writable


def test_a_bad_row_deep_in_a_long_file_is_named_by_its_line(tmp_path):
    path = tmp_path / "long.csv"
    path.write_text(_long_text(bad_row=25_000))
    with pytest.raises(RecordingError, match="line 25003: column ay is not a number"):
        read_recording(path)
    path.write_text(_long_text(bad_row=25_000, bad_cell="nan"))
    with pytest.raises(RecordingError, match="line 25003: column ay is nan"):
        read_recording(path)


def test_a_file_beyond_the_size_limit_is_refused_before_it_is_read(tmp_path, monkeypatch):
    import magcal.recording as recording

    path = tmp_path / "big.csv"
    path.write_text(_long_text(rows=2000))
    monkeypatch.setattr(recording, "MAX_RECORDING_BYTES", 1000)
    monkeypatch.setattr(recording.Path, "read_bytes", lambda self: pytest.fail("the file was read"))
    with pytest.raises(RecordingError, match="magcal reads recordings up to"):
        read_recording(path)


def test_utf16_and_bom(tmp_path):
    text = HEADER + "\n" + ROW + "\n"
    assert refused(text.encode("utf-16")).endswith("is UTF-16 (or binary), not UTF-8 text; save it as CSV in UTF-8")
    assert len(parse_recording(b"\xef\xbb\xbf" + text.encode())) == 1


def test_a_full_disk_before_the_first_row_leaves_no_file(tmp_path, monkeypatch):
    import errno

    from magcal.errors import OutputError
    from magcal.outputs import StreamingOutput

    def full(self, text):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(StreamingOutput, "write", full)
    with pytest.raises(OutputError, match="No space left on device"):
        RecordingWriter(tmp_path / "rec.csv")
    assert list(tmp_path.iterdir()) == []
