"""magcal.bounds and where it applies: fit, export, flash, restore.

The limits are the board's (firmware_protocol.record, SPEC.md §9): ArduPilot's soft-iron and field limits
(libraries/AP_Compass/CompassCalibrator.cpp fit_acceptable(): diagonal 0.2-5.0; |off-diagonal| < 1; field radius
150-950 mGauss), a Frobenius condition number of at most 15, and a hard iron of at most 600 µT per axis.
"""

import json

import numpy as np
import pytest

from magcal import bounds
from magcal.bounds import bound_problems, check_bounds
from magcal.calibration import Calibration
from magcal.errors import CalibrationRefused

from tests.magcal.test_writeback import cal_a


def test_the_numbers_are_the_boards():
    assert bounds.HARD_IRON_MAX_UT == 600.0  # SPEC.md §9: above ArduPilot's 180 µT, for phones
    assert bounds.SOFT_IRON_DIAGONAL == (0.2, 5.0) and bounds.SOFT_IRON_OFF_DIAGONAL_MAX == 1.0
    assert bounds.SOFT_IRON_CONDITION_MAX == 15.0  # Frobenius
    from firmware_protocol import record
    assert bounds.HARD_IRON_MAX_UT == record.HARD_IRON_MAX_UT
    assert bounds.FIELD_RANGE_UT == (150 / 10, 950 / 10)


def test_a_real_calibration_is_inside():
    """Real fits pass too: every `fit` of a simulated place in test_cli_offline.py exits 0 through the check."""
    assert bound_problems(cal_a()) == []
    assert bound_problems(Calibration.identity()) == []       # unknown field passes


@pytest.mark.parametrize("changes, phrase", [
    (dict(hard_iron=[600.5, 0, 0]), "hard iron x 600.5 µT is beyond ±600 µT"),
    (dict(hard_iron=[0, 0, -1e30]), "hard iron z -1e+30 µT"),
    (dict(soft_iron=np.diag([0.2, 1, 1])), "soft-iron diagonal [0,0] 0.2 is outside 0.2-5"),
    (dict(soft_iron=np.diag([1, 1, 5.0])), "soft-iron diagonal [2,2] 5 is outside 0.2-5"),
    (dict(soft_iron=[[1.5, 1.0, 0], [1.0, 1.5, 0], [0, 0, 1]]), "soft-iron off-diagonal [0,1] 1 has magnitude 1"),
    (dict(field_uT=14.9), "field 14.9 µT is outside 15-95 µT"),
    (dict(field_uT=95.5), "field 95.5 µT is outside 15-95 µT"),
    (dict(field_uT=0.5), "field 0.5 µT"),                     # gauss read as µT
])
def test_each_bound(changes, phrase):
    problems = bound_problems(cal_a(**changes))
    assert any(phrase in p for p in problems), problems


def test_the_condition_number_catches_what_the_diagonal_and_off_diagonal_limits_let_through():
    assert bound_problems(cal_a(soft_iron=np.diag([2.0, 0.3, 1.0]))) == []        # Frobenius condition 11.6
    skewed = [[4.9, 0.9, 0], [0.9, 0.21, 0], [0, 0, 1]]                             # every term inside its limit
    assert np.linalg.cond(skewed, "fro") > 15
    condition = np.linalg.cond(skewed, "fro")
    expected = f"soft-iron condition number {condition:.3g} (Frobenius) is above 15"
    assert bound_problems(cal_a(soft_iron=skewed)) == [expected]


def test_a_planar_calibrations_field_is_horizontal():
    assert bound_problems(cal_a(heading_mode="2d", field_uT=4.0)) == []   # near a magnetic pole
    assert bound_problems(cal_a(heading_mode="2d", field_uT=120.0)) == ["field 120 µT is outside 0-95 µT "
                                                                         "(horizontal field)"]


def test_refused_unless_forced():
    bad = cal_a(hard_iron=[900, -900, 900])
    with pytest.raises(CalibrationRefused, match="outside the physical bounds.*pass --force") as caught:
        check_bounds(bad, force=False, source="cal.json")
    assert caught.value.exit_code == 1 and str(caught.value).startswith("cal.json is outside")
    warnings = check_bounds(bad, force=True, source="cal.json")
    assert len(warnings) == 1 and "used anyway because of --force" in warnings[0]
    assert check_bounds(cal_a(), force=False) == []


# --- the commands ------------------------------------------------------------------------------------------


@pytest.fixture
def huge(tmp_path):
    path = tmp_path / "huge.json"
    cal_a(hard_iron=[1e30, 0, 0]).save(path)
    return path


def test_export_refuses_a_hard_iron_of_1e30(run_cli, huge, tmp_path):
    out = tmp_path / "params.txt"
    result = run_cli("export", huge, "--format", "ardupilot", "-o", out)
    assert result.exit_code == 1 and "outside the physical bounds" in result.stderr and not out.exists()
    assert result.stderr.count("\n") == 1
    forced = run_cli("export", huge, "--format", "ardupilot", "-o", out, "--force")
    assert forced.exit_code == 0 and "warning: " in forced.stderr and "COMPASS_OFS_X" in out.read_text()


def test_fit_refuses_a_fit_outside_the_bounds(run_cli, tmp_path, monkeypatch):
    """Place C with every distortion 6 times stronger gives a hard iron of about 180 µT; with the bound lowered to
    100 µT it is outside (distortion strong enough for the real 600 µT bound breaks the fits themselves first)."""
    monkeypatch.setattr(bounds, "HARD_IRON_MAX_UT", 100.0)
    rec, cal = tmp_path / "big.csv", tmp_path / "big.json"
    assert run_cli("simulate", "-o", rec, "--place", "C", "--distortion-scale", "6", "--seed", "1").exit_code == 0
    result = run_cli("fit", rec, "-o", cal)
    assert result.exit_code == 1 and "outside the physical bounds" in result.stderr and not cal.exists()
    forced = run_cli("fit", rec, "-o", cal, "--force", "--json")
    assert forced.exit_code == 0 and cal.exists()
    assert any("outside the physical bounds" in w for w in json.loads(forced.stdout)["warnings"])


def test_flash_and_restore_refuse_and_the_board_keeps_its_calibration(run_cli, tmp_path, monkeypatch):
    from devices.simulated.board import SimulatedBoard

    from magcal import cli_board
    from magcal.writeback import read_calibration

    sim = SimulatedBoard(seed=1)
    before = read_calibration(sim)
    monkeypatch.setattr(cli_board, "open_device", lambda device: sim)
    monkeypatch.setattr(cli_board, "close_quietly", lambda board: None)
    bad = tmp_path / "bad.json"
    cal_a(hard_iron=[900, -900, 900]).save(bad)
    for args in (("flash", bad, "sim://", "--yes", "--backup-dir", tmp_path), ("restore", bad, "sim://", "--yes")):
        result = run_cli(*args)
        assert result.exit_code == 1 and "outside the physical bounds" in result.stderr, result.output
    held = read_calibration(sim)
    assert (held is None and before is None) or np.allclose(held.hard_iron, before.hard_iron)
    assert not list(tmp_path.glob("backup-*"))  # refused before the board was touched


def test_writeback_refuses_even_without_the_cli():
    from devices.simulated.board import SimulatedBoard

    from magcal.writeback import write_calibration

    with pytest.raises(CalibrationRefused, match="outside the physical bounds"):
        write_calibration(SimulatedBoard(seed=1), cal_a(field_uT=300.0), backup_dir="/nonexistent")


def test_flash_commits_nothing_out_of_bounds_to_the_c_emulator(run_cli, tmp_path):
    """A hard iron of (900, -900, 900) µT is refused before it reaches the C emulator; the board is unchanged."""
    from tests.doubles.emulator import EmulatorProcess, emulator_path

    binary = emulator_path(tmp_path / "build")
    if binary is None:
        pytest.skip("the C board emulator cannot be built here")
    bad = tmp_path / "bad.json"
    cal_a(hard_iron=[900, -900, 900]).save(bad)
    with EmulatorProcess(binary, flash=tmp_path / "flash.bin", fast=True) as emu:
        result = run_cli("flash", bad, emu.port, "--yes", "--backup-dir", tmp_path)
    assert result.exit_code == 1 and "hard iron x 900 µT is beyond ±600 µT" in result.stderr
    with EmulatorProcess(binary, flash=tmp_path / "flash.bin", fast=True) as emu:
        held = json.loads(run_cli("read", emu.port, "--json").stdout)["stored"]
    assert held is None or max(abs(v) for v in held["hard_iron_uT"]) < 180


@pytest.mark.parametrize("deviation, phrase", [
    ([46, 0, 0, 0, 0], "deviation A 46° is beyond ±45°"),
    ([0, 0, 0, 0, -330243.4], "deviation E -3.302e+05° is beyond ±45°"),   # the still recording
    ([0, 40, 40, 0, 0], "the deviation curve folds back"),               # each term inside, the sum is not
])
def test_deviation_is_bounded(deviation, phrase):
    problems = bound_problems(cal_a(deviation=deviation))
    assert any(phrase in p for p in problems), problems


def test_a_real_deviation_passes():
    # the paper's disturbed place C needs terms of ~10-20°; the curve keeps the heading turning with the board
    assert bound_problems(cal_a(deviation=[5.0, -18.0, 12.0, 6.0, -4.0])) == []
