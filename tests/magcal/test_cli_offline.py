"""fit / heading / export as a user runs them: files written, columns, exit codes for bad input."""

import json

import numpy as np
import pytest

from magcal.angles import wrap_180
from magcal.calibration import Calibration
from magcal.recording import read_recording, write_recording
from magcal.simulation import simulated_recording


@pytest.fixture(scope="module")
def turn_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "turn.csv"
    write_recording(path, simulated_recording(place="A", seed=5, still_s=5.0))
    return path


def test_fit_saves_calibration_and_session_headings(run_cli, turn_file, tmp_path):
    cal_path, headings = tmp_path / "cal.json", tmp_path / "h.csv"
    result = run_cli("fit", turn_file, "--method", "joint", "-o", cal_path, "--headings", headings, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["method"] == "joint"
    cal = Calibration.load(cal_path)
    assert cal.method == "joint"
    rec = read_recording(turn_file)
    lines = headings.read_text().splitlines()
    assert lines[0] == "t,heading" and len(lines) - 1 == rec.has_mag.sum()
    t, h = np.loadtxt(headings, delimiter=",", skiprows=1, unpack=True)
    np.testing.assert_allclose(t, rec.t[rec.has_mag], atol=1e-6)
    err = wrap_180(h - rec.extra["heading_true"][rec.has_mag])
    assert np.sqrt(np.mean(err**2)) < 8.0  # place A's floor is ~5 deg (room dipoles no calibration removes)


def test_auto_says_why(run_cli, turn_file):
    result = run_cli("fit", turn_file)
    assert result.exit_code == 0, result.output
    assert result.output.startswith("method: ") and "(" in result.output.splitlines()[0]


def test_heading_applies_a_saved_calibration_to_another_session(run_cli, turn_file, tmp_path):
    cal_path = tmp_path / "cal.json"
    assert run_cli("fit", turn_file, "--method", "joint", "-o", cal_path).exit_code == 0
    other = tmp_path / "other.csv"
    write_recording(other, simulated_recording(place="A", seed=11, start_heading_deg=200.0, still_s=5.0))
    out = tmp_path / "h.csv"
    result = run_cli("heading", other, "-c", cal_path, "-o", out, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["true_rms_deg"] < 8.0
    assert out.read_text().splitlines()[0] == "t,heading"


def test_too_little_rotation_is_refused_with_exit_1(run_cli, tmp_path):
    rec = simulated_recording(place="A", seed=2, still_s=5.0)
    half = rec.select(rec.t < float(rec.metadata["turn_start_s"]) + 10)  # a third of a turn
    path = tmp_path / "short.csv"
    write_recording(path, half)
    result = run_cli("fit", path, "--method", "joint")
    assert result.exit_code == 1
    assert "Traceback" not in result.output and "turn" in result.output


def test_bad_recording_is_a_usage_error_naming_the_line(run_cli, tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("t,ax,ay,az,gx,gy,gz,mx,my,mz\n0,0,0,-9.8,0,0,0,1,2,3\n0.1,0,0,-9.8,0,0,0,1,2\n")
    result = run_cli("fit", path)
    assert result.exit_code == 2
    assert "bad.csv line 3" in result.output


def test_missing_or_broken_calibration_file(run_cli, turn_file, tmp_path):
    result = run_cli("heading", turn_file, "-c", tmp_path / "none.json")
    assert result.exit_code == 2 and "none.json" in result.output
    broken = tmp_path / "broken.json"
    broken.write_text('{"format_version": 1, "hard_iron')
    result = run_cli("heading", turn_file, "-c", broken)
    assert result.exit_code == 2 and "broken.json" in result.output


@pytest.mark.parametrize("fmt, marker", [("ardupilot", "COMPASS_OFS_X"), ("c", "#"), ("adafruit", "mag_hardiron")])
def test_export_formats(run_cli, tmp_path, fmt, marker):
    cal_path = tmp_path / "cal.json"
    Calibration.identity().save(cal_path)
    result = run_cli("export", cal_path, "--format", fmt)
    assert result.exit_code == 0, result.output
    assert marker in result.output


def test_compare_shows_every_method_and_the_truth(run_cli, turn_file):
    result = run_cli("compare", turn_file, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    names = [row["method"] for row in report["methods"]]
    assert names == ["joint", "ellipsoid", "sinusoidal", "linear", "conventional", "current (identity)"]
    joint, current = report["methods"][0], report["methods"][-1]
    assert joint["refused"] is None and joint["true_rms_deg"] < 8.0
    assert joint["evidence_deg"] < current["evidence_deg"]  # the uncalibrated board is worse on the evidence too
    assert report["evidence"] == "heading against the gyro over the turn"
    assert report["methods"][1]["refused"]  # a flat turn leaves the 3-D ellipsoid undetermined
    assert report["auto"]["method"] == "joint" and report["auto"]["reason"]


@pytest.mark.slow
def test_evaluate_reproduces_table_one_rows(run_cli):
    result = run_cli("evaluate", "--seeds", "1", "--json")
    assert result.exit_code == 0, result.output
    table = json.loads(result.output)
    assert list(table["places"]) == ["A", "B", "C"] and table["seeds"] == 1
    assert table["targets"] and all(check["ok"] for check in table["targets"].values())
    text = run_cli("evaluate", "--seeds", "1").output
    assert "(13.3)" in text and "oracle" in text and "cross-session" in text
