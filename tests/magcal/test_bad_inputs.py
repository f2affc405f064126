"""A seeded bad-input campaign: every class of wrong input, made from the simulated board, through `magcal fit`.

Each input is a plausible mistake a user makes (a unit, an axis map, a board that never turned, a sensor that
stopped, a file too short, another encoding, a file that is not a recording at all). None may exit 0 without a
warning, none may crash (70), and each is refused before the fit runs, so it finishes at once. Good recordings
(the simulated places, the real phones and BROAD boards) must pass the same checks: no false refusals.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parent))

from motion3d import tumble  # noqa: E402

from devices.simulated.hand import Still  # noqa: E402
from devices.simulated.simulate import BoardSimulator  # noqa: E402
from magcal.cli import cli  # noqa: E402
from magcal.exit_codes import ExitCode  # noqa: E402
from magcal.plausibility import ImplausibleRecording, NoCalibrationMotion, check_recording  # noqa: E402
from magcal.recording import Recording, read_recording, write_recording  # noqa: E402
from magcal.simulation import simulated_recording  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SEED = 21


def _with(rec: Recording, **arrays) -> Recording:
    parts = {"t": rec.t, "accel": rec.accel, "gyro": rec.gyro, "mag": rec.mag, **arrays}
    return Recording(parts["t"], parts["accel"], parts["gyro"], parts["mag"], source=rec.source)


def _still(seed: int) -> Recording:
    """The README's `magcal record sim:// --duration 40` without prompts: the virtual hand holds the board still."""
    board = BoardSimulator("A", seed=seed)
    board.script.extend([Still(40.0)])
    return Recording.from_columns(board.read(), source="still")


@pytest.fixture(scope="module")
def turn():
    return simulated_recording(place="A", seed=SEED)


@pytest.fixture(scope="module")
def tumbled():
    return tumble(seed=SEED, seconds=30.0)


def _cases(turn: Recording, tumbled: Recording) -> dict:
    """name -> (Recording or bytes, file suffix, the words the refusal must contain)."""
    mag_rows = turn.has_mag
    unit_mag = turn.mag / np.linalg.norm(turn.mag, axis=1, keepdims=True)
    stuck = np.where(mag_rows[:, None], turn.mag[np.argmax(mag_rows)], np.nan)
    flipped = tumbled.mag * [1.0, -1.0, 1.0]
    level_flipped = turn.mag * [1.0, -1.0, 1.0]
    csv = _csv_bytes(turn)
    garbage = np.random.default_rng(SEED).bytes(200_000)
    return {
        "mag in gauss": (_with(turn, mag=turn.mag / 100), ".csv", "gauss"),
        "mag in milligauss": (_with(turn, mag=turn.mag * 10), ".csv", "milligauss"),
        "mag in tesla": (_with(turn, mag=turn.mag * 1e-6), ".csv", "tesla"),
        "mag in nanotesla": (_with(turn, mag=turn.mag * 1e3), ".csv", "nanotesla"),
        "accel in g": (_with(turn, accel=turn.accel / 9.80665), ".csv", "in g"),
        "accel in milli-g": (_with(turn, accel=turn.accel / 9.80665 * 1e3), ".csv", "milli-g"),
        "gyro in deg/s": (_with(turn, gyro=np.degrees(turn.gyro)), ".csv", "degrees per second"),
        "gyro in deg/s, 3-D": (_with(tumbled, gyro=np.degrees(tumbled.gyro)), ".csv", "degrees per second"),
        "time in ms": (_with(turn, t=turn.t * 1e3), ".csv", "milliseconds"),
        "time in µs": (_with(turn, t=turn.t * 1e6), ".csv", "microseconds"),
        "mag y mirrored, level turn": (_with(turn, mag=level_flipped), ".csv", "mirrored"),
        "mag x,y swapped, level turn": (_with(turn, mag=turn.mag[:, [1, 0, 2]]), ".csv", "mirrored"),
        "mag y mirrored, 3-D": (_with(tumbled, mag=flipped), ".csv", "mag:x,-y,z"),
        "mag x,y swapped, 3-D": (_with(tumbled, mag=tumbled.mag[:, [1, 0, 2]]), ".csv", "mag:y,x,z"),
        "board held still": (_still(SEED), ".csv", "did not turn"),
        "mag stuck": (_with(turn, mag=stuck), ".csv", "stuck"),
        "mag all zero": (_with(turn, mag=np.where(mag_rows[:, None], np.zeros(3), np.nan)), ".csv", "zero"),
        "mag normalised to 1": (_with(turn, mag=unit_mag), ".csv", "normalises"),
        "mag normalised to 100 µT": (_with(turn, mag=unit_mag * 100), ".csv", "normalises"),
        "0 rows": (csv[:csv.index(b"\n") + 1], ".csv", "no data rows"),
        "1 row": (turn.select(slice(0, 1)), ".csv", "magnetometer reading"),
        "3 rows": (turn.select(slice(0, 3)), ".csv", "magnetometer reading"),
        "UTF-16": (csv.decode().encode("utf-16"), ".csv", "UTF-16"),
        "Latin-1 header": ("# µT\n".encode("latin-1") + b"t,ax,ay,az,gx,gy,gz,mx,my,m\xb5\n0,0,0,-9.8,0,0,0,1,2,3\n",
                           ".csv", "not UTF-8"),
        "repeated time": (_with(turn, t=np.where(np.arange(len(turn)) == 50, turn.t[49], turn.t)), ".csv",
                          "time does not increase"),
        **{f"garbage {suffix}": (garbage, suffix, "") for suffix in (".csv", ".bin", ".ulg", ".bag", ".tlog", ".mcap")},
    }


def _csv_bytes(rec: Recording) -> bytes:
    from io import StringIO

    from magcal.recording import RecordingWriter

    out = StringIO()
    RecordingWriter("-", file=out).write_recording(rec)
    return out.getvalue().encode()


@pytest.mark.slow  # 31 files through the CLI: ~3 s on an idle machine
def test_every_bad_input_is_refused_at_once_in_one_sentence(turn, tumbled, tmp_path):
    failures = []
    for name, (content, suffix, words) in _cases(turn, tumbled).items():
        path = tmp_path / (name.replace(" ", "_").replace(",", "").replace("/", "-") + suffix)
        if isinstance(content, Recording):
            write_recording(path, content)
        else:
            path.write_bytes(content)
        start = time.perf_counter()
        run = CliRunner().invoke(cli, ["fit", str(path)])
        seconds = time.perf_counter() - start
        text = run.output
        if run.exit_code == 0 and "warning" not in text:
            failures.append(f"{name}: exit 0 without a warning")
        elif run.exit_code not in (ExitCode.CALIBRATION_REFUSED, ExitCode.USAGE):
            failures.append(f"{name}: exit {run.exit_code}: {text.strip()[-300:]}")
        elif words.lower() not in text.lower():
            failures.append(f"{name}: the refusal does not say {words!r}: {text.strip()}")
        elif "Traceback" in text or len(text.strip().splitlines()) != 1:
            failures.append(f"{name}: not one sentence: {text.strip()[:300]}")
        if seconds > 20.0:  # a hang guard, not a benchmark: each refusal comes before any fit
            failures.append(f"{name}: took {seconds:.0f} s")
    assert not failures, "\n".join(failures)


def test_the_readme_still_recording_says_the_board_did_not_turn(tmp_path):
    path = tmp_path / "rec.csv"
    write_recording(path, _still(0))
    run = CliRunner().invoke(cli, ["fit", str(path)])
    assert run.exit_code == ExitCode.CALIBRATION_REFUSED, run.output
    assert "the board did not turn" in run.output


def test_a_bom_recording_reads_like_the_plain_one(turn, tmp_path):
    plain = _csv_bytes(turn.select(slice(0, 50)))
    crlf = plain.replace(b"\n", b"\r\n")
    for text in (b"\xef\xbb\xbf" + plain, crlf, b"\xef\xbb\xbf" + crlf):
        path = tmp_path / "bom.csv"
        path.write_bytes(text)
        rec = read_recording(path)
        np.testing.assert_allclose(rec.mag[rec.has_mag], turn.mag[:50][turn.has_mag[:50]], atol=1e-5)


@pytest.mark.parametrize("place", ["A", "B", "C"])
def test_the_simulated_places_pass_every_check(place):
    for seed in range(3):
        check_recording(simulated_recording(place=place, seed=seed))
        check_recording(tumble(seed=seed, seconds=20.0))


def test_the_real_fixtures_pass_every_check():
    paths = sorted((REPO / "fixtures" / "real").glob("*.csv")) + sorted((REPO / "fixtures" / "broad").glob("*.csv"))
    checked = 0
    for path in paths:
        try:
            rec = read_recording(path)
        except Exception:  # the truth files beside the recordings have other columns
            continue
        check_recording(rec)
        checked += 1
    assert checked >= 5


def test_a_log_reaches_the_same_time_check_with_a_row_number():
    rec = simulated_recording(place="A", seed=1)
    t = rec.t.copy()
    t[100] = t[99]
    with pytest.raises(ImplausibleRecording.__mro__[1], match="row 101: time does not increase"):
        check_recording(Recording(t, rec.accel, rec.gyro, rec.mag, source="log.bin"))


def test_refusals_name_the_class_of_problem():
    rec = simulated_recording(place="A", seed=1)
    with pytest.raises(ImplausibleRecording):
        check_recording(_with(rec, mag=rec.mag / 100))
    with pytest.raises(NoCalibrationMotion):
        check_recording(_still(1))
    assert math.isclose(float(np.median(np.diff(rec.t))), 0.01)


def test_heading_checks_units_and_axes_but_takes_a_still_board(short_turn_files, tmp_path):
    turn = read_recording(short_turn_files / "turn.csv")
    cal = str(short_turn_files / "fit.json")
    for name, rec, code in (("deg.csv", _with(turn, gyro=np.degrees(turn.gyro)), ExitCode.USAGE),
                            ("ms.csv", _with(turn, t=turn.t * 1e3), ExitCode.USAGE),
                            ("still.csv", _still(2), ExitCode.OK)):
        write_recording(tmp_path / name, rec)
        run = CliRunner().invoke(cli, ["heading", str(tmp_path / name), "-c", cal])
        assert run.exit_code == code, (name, run.output)
