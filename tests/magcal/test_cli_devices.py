"""`magcal devices / stream / record` through click's runner on the main group."""

import json

import pytest
from click.testing import CliRunner

from magcal.cli import cli
from magcal.recording import read_recording


@pytest.fixture
def run():
    def invoke(*args):
        return CliRunner().invoke(cli, [str(a) for a in args], prog_name="magcal")

    return invoke


def test_stream_json_lines(run):
    result = run("stream", "sim://?seed=2&rate=100&mag_rate=50", "--duration", "1", "--json")
    assert result.exit_code == 0, result.output
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(lines) == 101  # t = 0 .. 1.0 s inclusive at 100 Hz
    assert lines[0]["t"] == 0.0 and lines[-1]["t"] == pytest.approx(1.0)
    assert sum(line["mag"] is None for line in lines) in (50, 51)  # 50 Hz mag of 100 Hz, phase from the seed
    assert abs(lines[0]["accel"][2] + 9.81) < 0.5
    assert "101 samples" in result.stderr and "0 dropped" in result.stderr


def test_record_writes_a_valid_recording(run, tmp_path):
    out = tmp_path / "rec.csv"
    result = run("record", "sim://?seed=3&script=still:1,turn:90:45&drop_every=50", "-o", out, "--duration", "4")
    assert result.exit_code == 0, result.output
    rec = read_recording(out)
    assert len(rec) == 401 - 8  # every 50th sample was lost on the way
    assert "8 dropped samples" in result.stdout
    assert rec.metadata["board"] == "magcal sim" and rec.metadata["sim_hard_iron"] == "4.7 -3.3 7.6"
    turned = abs(rec.gyro[:, 2].sum() * 0.01)
    assert 1.3 < turned < 1.9  # the scripted 90 degree turn (1.57 rad), plus gyro bias and drops


def test_record_a_replay_ends_at_the_capture_end(run, tmp_path):
    out = tmp_path / "replay.csv"
    result = run("record", "replay://fixtures/hid/broad36_protocol.jsonl", "-o", out, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["rows"] == len(read_recording(out)) > 100 and summary["dropped_samples"] == 0


def test_ctrl_c_keeps_what_was_written(run, tmp_path, monkeypatch):
    from devices.simulated.board import SimulatedBoard

    real = SimulatedBoard.read_samples
    calls = {"n": 0}

    def interrupted(self, timeout=0.5):
        calls["n"] += 1
        if calls["n"] > 5:
            raise KeyboardInterrupt
        return real(self, timeout)

    monkeypatch.setattr(SimulatedBoard, "read_samples", interrupted)
    out = tmp_path / "cut.csv"
    result = run("record", "sim://", "-o", out)
    assert result.exit_code == 130, result.output  # README "Exit codes": interrupted
    assert "interrupted" in result.stdout
    assert len(read_recording(out)) == 25  # five reads of 0.05 s at 100 Hz


def test_device_errors_are_one_sentence_and_exit_3(run, tmp_path):
    result = run("stream", "/dev/ttyNOSUCH9")
    assert result.exit_code == 3
    assert result.stderr.strip() == ("magcal: There is no serial port /dev/ttyNOSUCH9; check the cable and the name "
                                     "(`magcal devices` lists the ports it can see).")
    result = run("record", "sim://?color=red", "-o", tmp_path / "x.csv")
    assert result.exit_code == 2 and "sim:// has no option 'color'" in result.stderr  # a malformed address is usage


def test_devices_lists_sections(run):
    result = run("devices", "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert set(data) == {"serial", "hid", "i2c", "notes"}
    text = run("devices")
    assert "Serial ports:" in text.stdout and "HID interfaces:" in text.stdout and "I2C buses:" in text.stdout
