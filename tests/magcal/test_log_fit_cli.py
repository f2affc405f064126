"""`fit`, `export`, `heading` and `convert` on logs as a user runs them: the flown calibration carried through a
CSV, exported back exactly, the forced mark, every compass, and headings in the log's clock.

The log readers are other modules' (magcal/logs/); these tests stand in for them with recordings that carry what
the readers deliver (tests/magcal/flight_log.py), either in a CSV or handed to the command in place of reading.
"""

import json

import numpy as np
import pytest

from magcal.calibration import Calibration
from magcal.earth_field import from_location
from magcal.logs.current_metadata import KEY, to_metadata
from magcal.recording import read_recording, write_recording
from magcal.simulation import simulated_recording
from tests.magcal.flight_log import flight, flown

HARD = np.array([12.345678, -8.7654321, 20.1234567])  # values whose float32 digits a float round trip would change
SOFT = np.array([[1.0512345, 0.0212345, 0.0], [0.0212345, 0.9512345, 0.0112345], [0.0, 0.0112345, 1.0012345]])


def parse_params(text: str) -> dict:
    rows = [line.replace("\t", ",").split(",") for line in text.splitlines() if line and not line.startswith("#")]
    return {name: value for name, value in rows}


def flight_csv(path, current, **options):
    rec = flight(seconds=60.0, hard_iron=HARD, soft_iron=SOFT, **options)
    rec.metadata[KEY] = to_metadata(current)
    write_recording(path, rec)
    return path


@pytest.fixture(scope="module")
def kept(tmp_path_factory):
    """A flight whose flown calibration is the truth, fitted from its CSV: (calibration file, fit report)."""
    from click.testing import CliRunner

    from magcal.cli import cli

    folder = tmp_path_factory.mktemp("kept")
    csv = flight_csv(folder / "flight.csv", flown(HARD, SOFT, compass=2))
    result = CliRunner().invoke(cli, ["fit", str(csv), "-o", str(folder / "cal.json"), "--json"])
    assert result.exit_code == 0, result.output
    return folder / "cal.json", json.loads(result.stdout)


def test_convert_keeps_the_flown_calibration_and_reading_the_csv_restores_it(run_cli, tmp_path, monkeypatch):
    rec = flight(seconds=20.0, hard_iron=HARD, soft_iron=SOFT)
    rec.current = flown(HARD, SOFT, compass=2)
    monkeypatch.setattr("magcal.cli_logs.read_recording", lambda path, **options: rec)
    out = tmp_path / "flight.csv"
    result = run_cli("convert", tmp_path / "flight.bin", "-o", out, "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["current_calibration"]["method"] == "flown"
    assert f"# {KEY}: " in out.read_text()
    back = read_recording(out)
    assert back.current == rec.current  # every number exact, device parameters included


def test_a_broken_flown_calibration_line_is_one_sentence(run_cli, tmp_path):
    rec = flight(seconds=20.0, hard_iron=HARD)
    rec.metadata[KEY] = '{"format_version": 1, "method": "flown"'
    write_recording(tmp_path / "bad.csv", rec)
    result = run_cli("fit", tmp_path / "bad.csv")
    assert result.exit_code == 2
    assert f"has a {KEY} metadata line that is not a calibration" in result.stderr


def test_a_csv_fit_is_judged_against_the_flown_calibration(kept):
    path, report = kept
    assert report["kept_current"] and report["log"]["current_calibration"] == "flown"
    assert "current flown calibration" in report["reason"]
    assert Calibration.load(path).method == "flown"
    rows = report["log"]["reference_agreement"]
    assert rows[0]["candidate"] == "current" and rows[0]["rms_deg"] < 2.0


def test_a_kept_calibration_exports_exactly_the_flown_parameters(kept, run_cli):
    path, _ = kept
    params = flown(HARD, SOFT, compass=2).device["params"]
    result = run_cli("export", path, "--format", "ardupilot")
    assert result.exit_code == 0, result.output
    written = parse_params(result.stdout)
    assert set(written) == set(params)  # compass 2's names (COMPASS_OFS2_X, ...), the log's own set
    for name, value in params.items():
        assert np.float32(float(written[name])) == np.float32(value), name
    # the same parameters for compass 1's slot, when asked
    renamed = parse_params(run_cli("export", path, "--format", "ardupilot", "--compass", "1").stdout)
    assert float(renamed["COMPASS_OFS_X"]) == float(written["COMPASS_OFS2_X"])


def test_a_kept_px4_calibration_exports_its_cal_mag_parameters(run_cli, tmp_path):
    params = {"CAL_MAG0_XOFF": 0.1234567, "CAL_MAG0_YOFF": -0.0876543, "CAL_MAG0_ZOFF": 0.2012345,
              "CAL_MAG0_XSCALE": 1.0512345, "CAL_MAG0_YSCALE": 0.9512345, "CAL_MAG0_ZSCALE": 1.0012345,
              "CAL_MAG0_XODIAG": 0.0212345, "CAL_MAG0_YODIAG": 0.0, "CAL_MAG0_ZODIAG": 0.0112345, "CAL_MAG0_ROT": 0}
    px4 = Calibration(HARD, SOFT, np.zeros(5), "tilt", np.nan, np.nan, "flown",
                      device={"autopilot": "px4", "compass": 1, "params": params})
    csv = flight_csv(tmp_path / "px4.csv", px4)
    assert run_cli("fit", csv, "-o", tmp_path / "cal.json").exit_code == 0
    result = run_cli("export", tmp_path / "cal.json", "--format", "px4")
    assert result.exit_code == 0, result.output
    written = parse_params(result.stdout)
    assert {k: float(v) for k, v in written.items()} == pytest.approx(params, rel=1e-7)
    assert all(np.float32(float(written[k])) == np.float32(v) for k, v in params.items())
    # a calibration magcal fitted is in the body frame: not written as PX4's sensor-frame parameters
    fitted = Calibration(HARD, SOFT, np.zeros(5), "tilt", np.nan, np.nan, "joint")
    fitted.save(tmp_path / "joint.json")
    refused = run_cli("export", tmp_path / "joint.json", "--format", "px4")
    assert refused.exit_code == 2 and "--format px4 writes a kept PX4 calibration" in refused.stderr


def test_a_forced_calibration_says_so_and_export_warns(run_cli, tmp_path):
    rec = simulated_recording(place="A", seed=2, still_s=5.0)
    short = rec.select(rec.t < float(rec.metadata["turn_start_s"]) + 10)  # a third of a turn: refused unforced
    write_recording(tmp_path / "short.csv", short)
    assert run_cli("fit", tmp_path / "short.csv", "--method", "conventional").exit_code == 1
    result = run_cli("fit", tmp_path / "short.csv", "--method", "conventional", "--force", "-o", tmp_path / "c.json")
    assert result.exit_code == 0, result.output
    data = json.loads((tmp_path / "c.json").read_text())
    assert data["forced"] and any("forced past a quality gate" in gate for gate in data["forced"])
    exported = run_cli("export", tmp_path / "c.json", "--format", "ardupilot")
    assert exported.exit_code == 0
    assert "warning: this calibration was taken with --force" in exported.stderr
    assert "# WARNING: this calibration was taken with --force" in exported.stdout
    as_json = json.loads(run_cli("export", tmp_path / "c.json", "--format", "c", "--json").stdout)
    assert as_json["forced"] and any("--force" in w for w in as_json["warnings"])
    # an unforced fit has no mark, and its export no warning
    assert run_cli("fit", tmp_path / "short.csv", "--method", "conventional", "--force").exit_code == 0
    fine = flight_csv(tmp_path / "fine.csv", flown(HARD, SOFT))
    assert run_cli("fit", fine, "-o", tmp_path / "fine.json").exit_code == 0
    assert "forced" not in json.loads((tmp_path / "fine.json").read_text())
    assert "warning" not in run_cli("export", tmp_path / "fine.json", "--format", "ardupilot").stderr


@pytest.fixture
def two_compass_log(monkeypatch, tmp_path):
    """A log with compasses 1 and 2 read through the reader's interface: compass 1 flew with the truth, compass 2
    with a wrong hard iron."""
    hard2 = np.array([-5.0, 9.0, -14.0])
    calls = []

    def read(path, compass=None, **options):
        calls.append(compass)
        number = compass or 1
        rec = flight(seconds=45.0, hard_iron=HARD if number == 1 else hard2, soft_iron=SOFT if number == 1 else None,
                     compasses="1,2", seed=number)
        rec.metadata["compass"] = str(number)
        rec.current = flown(HARD, SOFT, compass=1) if number == 1 else flown(hard2 + [9.0, 7.0, 0.0], compass=2)
        return rec

    monkeypatch.setattr("magcal.cli_offline.read_recording", read)
    return tmp_path / "flight.bin", calls


def test_every_compass_is_fitted_by_default(run_cli, two_compass_log, tmp_path):
    log, calls = two_compass_log
    result = run_cli("fit", log, "-o", tmp_path / "cal.json")
    assert result.exit_code == 0, result.output
    assert calls == [None, 2]  # each compass read through the reader
    first, second = Calibration.load(tmp_path / "cal.json"), Calibration.load(tmp_path / "cal-compass2.json")
    assert first.method == "flown" and first.device["compass"] == 1  # compass 1: its flown calibration kept
    assert second.method != "flown" and second.device["compass"] == 2  # compass 2: replaced
    table = result.stdout.split("== every compass ==")[1].splitlines()
    assert table[1].startswith("compass") and table[2].split()[:3] == ["1", "kept", "flown"]
    assert table[3].split()[:2] == ["2", "new"] and table[3].endswith("cal-compass2.json")


def test_compass_all_in_json(run_cli, two_compass_log):
    log, _ = two_compass_log
    report = json.loads(run_cli("fit", log, "--compass", "all", "--json").stdout)
    assert [c["compass"] for c in report["compasses"]] == [1, 2]
    assert [c["kept_current"] for c in report["compasses"]] == [True, False]


def test_one_compass_when_named(run_cli, two_compass_log, tmp_path):
    log, calls = two_compass_log
    report = json.loads(run_cli("fit", log, "--compass", "2", "-o", tmp_path / "cal.json", "--json").stdout)
    assert calls == [2] and report["compass"] == 2 and not report["kept_current"]
    assert not (tmp_path / "cal-compass2.json").exists()
    assert run_cli("heading", log, "--compass", "all", "-c", tmp_path / "cal.json").exit_code == 2


def test_heading_on_a_log_uses_its_clock_and_gives_true_heading(run_cli, tmp_path):
    lat, lon = -35.36, 149.17
    rec = flight(seconds=60.0, hard_iron=HARD, soft_iron=SOFT, declination_deg=12.0, time_zero_s=83.25)
    rec.metadata.update(gps_lat=f"{lat}", gps_lon=f"{lon}", gps_alt_m="590")
    write_recording(tmp_path / "f.csv", rec)
    Calibration(HARD, SOFT, np.zeros(5), "tilt", np.nan, np.nan, "joint").save(tmp_path / "cal.json")
    result = run_cli("heading", tmp_path / "f.csv", "-c", tmp_path / "cal.json", "-o", tmp_path / "h.csv", "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    declination = from_location(f"{lat},{lon},0.59").declination_deg
    assert summary["time_zero_s"] == 83.25 and summary["declination_deg"] == pytest.approx(declination)
    lines = (tmp_path / "h.csv").read_text().splitlines()
    assert lines[0].startswith("# t: the log's own clock, s (recording t + 83.25)")
    assert lines[1] == "t,heading,true_heading"
    t, heading, true = np.loadtxt(tmp_path / "h.csv", delimiter=",", skiprows=2, unpack=True)
    np.testing.assert_allclose(t, rec.t[rec.has_mag] + 83.25, atol=1e-6)
    np.testing.assert_allclose(((true - heading - declination + 180) % 360) - 180, 0, atol=2e-3)
    rows = {r["candidate"]: r for r in summary["reference_agreement"]}
    assert set(rows) == {"output", "calibration"}  # a CSV without a flown calibration has no third row
    assert rows["calibration"]["rms_deg"] < 2.0 and rows["output"]["rms_deg"] < 3.0
    # --location wins over the log's GPS position
    other = json.loads(run_cli("heading", tmp_path / "f.csv", "-c", tmp_path / "cal.json", "--location", "52,0",
                               "--json").stdout)
    assert other["declination_deg"] == pytest.approx(from_location("52,0").declination_deg)


def test_heading_of_a_plain_recording_is_unchanged(run_cli, tmp_path):
    rec = flight(seconds=30.0, hard_iron=HARD, soft_iron=SOFT)
    del rec.metadata["time_zero_s"]
    write_recording(tmp_path / "plain.csv", rec)
    Calibration(HARD, SOFT, np.zeros(5), "tilt", np.nan, np.nan, "joint").save(tmp_path / "cal.json")
    result = run_cli("heading", tmp_path / "plain.csv", "-c", tmp_path / "cal.json", "-o", tmp_path / "h.csv")
    assert result.exit_code == 0
    assert (tmp_path / "h.csv").read_text().splitlines()[0] == "t,heading"


def test_heading_applies_the_calibrations_motor_fit(run_cli, tmp_path):
    """A fit with a determined motor fit saves it; `heading` then compensates the readings with it, as ArduPilot
    does with the exported COMPASS_MOT, and agrees with the autopilot's yaw better than without it."""
    motor = np.array([0.25, -0.15, 0.1])  # µT per A: 3-4 µT at cruise current
    csv = flight_csv(tmp_path / "f.csv", flown(HARD, SOFT), motor_uT_per_A=motor)
    fitted = json.loads(run_cli("fit", csv, "-o", tmp_path / "cal.json", "--json").stdout)
    assert fitted["log"]["motor"]["determined"]
    cal = Calibration.load(tmp_path / "cal.json")
    np.testing.assert_allclose(cal.device["motor"]["mot_mG"], -10 * motor, atol=0.3)
    exported = parse_params(run_cli("export", tmp_path / "cal.json", "--format", "ardupilot").stdout)
    assert exported["COMPASS_MOTCT"] == "2" and float(exported["COMPASS_MOT_X"]) == pytest.approx(-2.5, abs=0.3)
    summary = json.loads(run_cli("heading", csv, "-c", tmp_path / "cal.json", "--json").stdout)
    assert summary["motor_compensation_from"] == "batt_current"
    rows = {r["candidate"]: r for r in summary["reference_agreement"]}
    assert rows["calibration"]["rms_deg"] < rows["current"]["rms_deg"] - 1.0


def test_a_compass_that_cannot_be_fitted_costs_the_others_nothing(run_cli, monkeypatch, tmp_path):
    from magcal.errors import RecordingError

    def read(path, compass=None, **options):
        if compass == 2:
            raise RecordingError(path, None, "has no MAG messages of compass 2")
        rec = flight(seconds=60.0, hard_iron=HARD, soft_iron=SOFT, compasses="1,2")
        rec.metadata["compass"] = "1"
        rec.current = flown(HARD, SOFT)
        return rec

    monkeypatch.setattr("magcal.cli_offline.read_recording", read)
    result = run_cli("fit", tmp_path / "f.bin", "-o", tmp_path / "cal.json")
    assert result.exit_code == 1
    assert "compass 2: " in result.stderr and "the other compasses' results were written" in result.stderr
    assert Calibration.load(tmp_path / "cal.json").method == "flown"
    assert not (tmp_path / "cal-compass2.json").exists()
    current = tmp_path / "cur.json"
    flown(HARD, SOFT).save(current)
    refused = run_cli("fit", tmp_path / "f.bin", "--current", current)
    assert refused.exit_code == 2 and "give --compass N" in refused.stderr
