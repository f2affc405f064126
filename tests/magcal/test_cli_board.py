"""`magcal read / flash / restore` through click's runner, against sim:// and the C board emulator on a real pty
(whose flash file persists across the emulator restarts that stand for power cycles)."""

import contextlib
import json

import pytest
from click.testing import CliRunner

from magcal import cli_board
from magcal.cli import cli
from magcal.calibration import Calibration
from magcal.writeback import calibration_to_record, record_differences

from tests.magcal.test_writeback import cal_a, cal_b, fail_set_cal


@pytest.fixture
def run(monkeypatch):
    monkeypatch.delenv("CI", raising=False)

    def invoke(*args, input=None, env=None):
        return CliRunner().invoke(cli, [str(a) for a in args], input=input, env=env, prog_name="magcal")

    return invoke


@pytest.fixture
def board(emulator, tmp_path):
    """A context manager starting the emulator on the test's flash file; it exits when the command closes it."""
    from tests.doubles.emulator import EmulatorProcess

    @contextlib.contextmanager
    def power_on():
        with EmulatorProcess(emulator, flash=tmp_path / "flash.bin", fast=True) as emu:
            yield emu.port

    return power_on


def holds(cal_dict, expected):
    return record_differences(calibration_to_record(expected),
                              calibration_to_record(Calibration.from_dict(cal_dict))) == []


def write_file(tmp_path, cal, name):
    path = tmp_path / name
    cal.save(path)
    return path


def flash(run, board, path, *options, input=None):
    with board() as port:
        return run("flash", path, port, "--backup-dir", path.parent / "backups", *options, input=input)


def read(run, board, *options):
    with board() as port:
        return run("read", port, *options)


def test_read_a_fresh_sim_board(run):
    result = run("read", "sim://?seed=5", "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["board"] == {"name": "magcal sim", "kind": "simulated", "firmware": "1.0.0",
                            "uid": "53494d3030303035"}
    assert out["active"]["method"] == "identity" and out["staged"] is None and out["stored"] is None
    text = run("read", "sim://?seed=5")
    assert text.exit_code == 0
    assert text.stdout.splitlines()[0] == ("board  magcal sim (simulated), firmware 1.0.0, uid 53494d3030303035")
    assert "staged none" in text.stdout and "stored none" in text.stdout and "method     identity" in text.stdout


def test_flash_then_read_gives_the_same_calibration(run, board, tmp_path):
    cal_file = write_file(tmp_path, cal_a(), "a.json")
    result = flash(run, board, cal_file, "--yes", "--json")
    assert result.exit_code == 0, result.output + result.stderr
    out = json.loads(result.stdout)
    assert out["verified"] and out["committed"] and out["attempts"] == 1
    assert out["board"]["uid"] == "4d43454d55000001" and out["board"]["name"] == "magcal-emulator"
    assert holds(out["calibration"], cal_a())
    backup = Calibration.load(out["backup"])
    assert backup.method == "identity"  # a new emulator's flash is erased
    # after a power cycle
    result = read(run, board, "--json", "-o", tmp_path / "back.json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert holds(out["active"], cal_a()) and holds(out["stored"], cal_a()) and out["staged"] is None
    assert holds(Calibration.load(tmp_path / "back.json").to_dict(), cal_a())
    text = read(run, board)
    assert "stored same as active" in text.stdout and "hard iron     12.300    -4.560     7.800 µT" in text.stdout


def test_flash_text_prints_the_backup_and_restore_brings_it_back(run, board, tmp_path):
    assert flash(run, board, write_file(tmp_path, cal_a(), "a.json"), "--yes").exit_code == 0
    result = flash(run, board, write_file(tmp_path, cal_b(), "b.json"), "--yes")
    assert result.exit_code == 0, result.output
    first = result.stdout.splitlines()[0]
    assert first.startswith("backed up the board's previous calibration to ")
    backup = first.rsplit(" ", 1)[1]
    assert "read back and verified; committed" in result.stdout
    assert holds(Calibration.load(backup).to_dict(), cal_a())
    with board() as port:
        result = run("restore", backup, port, "--yes", "--json")
    assert result.exit_code == 0, result.output
    assert holds(json.loads(result.stdout)["calibration"], cal_a())
    assert holds(json.loads(read(run, board, "--json").stdout)["stored"], cal_a())


@pytest.mark.parametrize("answer, code, why", [
    ("", 2, "no terminal to confirm the write on (end of input); pass --yes"),
    ("n\n", 4, "the write was declined; pass --yes"),
])
def test_flash_asks_and_no_or_end_of_input_writes_nothing(run, board, tmp_path, answer, code, why):
    """README "Exit codes": a declined write is 4; no one to ask (end of input) is 2 and says to pass --yes."""
    assert flash(run, board, write_file(tmp_path, cal_a(), "a.json"), "--yes").exit_code == 0
    result = flash(run, board, write_file(tmp_path, cal_b(), "b.json"), input=answer)
    assert result.exit_code == code
    assert "Write the joint calibration from" in result.stderr
    assert why in result.stderr
    assert holds(json.loads(read(run, board, "--json").stdout)["stored"], cal_a())


def test_flash_asks_and_yes_writes(run, board, tmp_path):
    result = flash(run, board, write_file(tmp_path, cal_b(), "b.json"), input="y\n")
    assert result.exit_code == 0, result.output
    assert holds(json.loads(read(run, board, "--json").stdout)["stored"], cal_b())


def test_under_ci_flash_does_not_ask(run, tmp_path):
    result = run("flash", write_file(tmp_path, cal_a(), "a.json"), "sim://", "--backup-dir", tmp_path,
                 env={"CI": "true"})
    assert result.exit_code == 2
    assert "CI is set" in result.stderr and "pass --yes" in result.stderr and "Write the" not in result.stderr
    assert not list(tmp_path.glob("backup-*"))


def test_no_commit_stages_only(run, board, tmp_path):
    assert flash(run, board, write_file(tmp_path, cal_a(), "a.json"), "--yes").exit_code == 0
    result = flash(run, board, write_file(tmp_path, cal_b(), "b.json"), "--yes", "--no-commit")
    assert result.exit_code == 0, result.output
    assert "staged but NOT committed" in result.stdout
    assert holds(json.loads(read(run, board, "--json").stdout)["active"], cal_a())


def test_errors_are_one_sentence_with_their_exit_code(run, tmp_path, monkeypatch):
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    result = run("flash", broken, "sim://", "--yes")
    assert result.exit_code == 2 and "broken.json is not a valid calibration file" in result.stderr
    big = write_file(tmp_path, cal_a(hard_iron=[0, 0, 1500.0]), "big.json")
    result = run("flash", big, "sim://", "--yes")
    assert result.exit_code == 1 and "outside the physical bounds" in result.stderr and "--force" in result.stderr
    result = run("flash", big, "sim://", "--yes", "--force")  # past the host's bounds, still beyond the record's
    assert result.exit_code == 1 and "cannot be written to a board" in result.stderr
    result = run("read", tmp_path / "no-such-port")
    assert result.exit_code == 3 and "There is no serial port" in result.stderr

    from devices.simulated.board import SimulatedBoard

    sim = SimulatedBoard(seed=1)
    fail_set_cal(sim, ["BUSY"] * 3)
    monkeypatch.setattr(cli_board, "open_device", lambda device: sim)
    result = run("flash", write_file(tmp_path, cal_a(), "a.json"), "sim://", "--yes", "--backup-dir", tmp_path)
    assert result.exit_code == 3
    assert result.stderr.count("\n") == 1 and "the board keeps its previous calibration" in result.stderr
    assert result.stderr.startswith("magcal: Writing the calibration to magcal sim failed")
