"""The command line as a user meets it: help, version, simulate, exit codes."""

import importlib
import inspect
import json
import subprocess
import sys

import click
import pytest

from magcal import __version__
from magcal.cli import COMMANDS, cli
from magcal.recording import read_recording

HEAVY = ("numpy", "scipy", "matplotlib", "serial")


def _loaded_after(code: str) -> list[str]:
    """The heavy modules a fresh interpreter holds after running `code`."""
    probe = f"import sys\n{code}\nprint('loaded:', *(m for m in {HEAVY!r} if m in sys.modules))"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.splitlines()[-1].split()[1:]


def test_the_listing_and_a_light_command_load_no_numpy():
    """`magcal --help` and `magcal devices --help` import no command module that needs numpy or scipy."""
    assert _loaded_after("import magcal.cli") == []
    listing = "from magcal.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass"
    assert _loaded_after(listing) == []
    light = listing.replace("['--help']", "['devices', '--help']")
    assert _loaded_after(light) == []
    heavy = listing.replace("['--help']", "['fit', '--help']")
    assert "numpy" in _loaded_after(heavy)  # the probe can see an import: fit's module does load numpy
    assert "scipy" not in _loaded_after(heavy)  # and not scipy: its fits are numpy's (magcal/fit/lsq.py)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_each_listed_summary_is_the_commands_own_first_paragraph(name):
    """The table's summary (shown without importing) is the one click would make from the command's help."""
    where, summary = COMMANDS[name]
    module, attribute = where.split(":")
    command = getattr(importlib.import_module(module), attribute)
    assert isinstance(command, click.Command) and command.short_help is None and not command.hidden
    own = " ".join(inspect.cleandoc(command.help).split("\n\n")[0].split())
    assert own == summary
    for limit in (20, 45, 74, 94):
        assert command.get_short_help_str(limit) == click.Command(name, help=summary).get_short_help_str(limit)


def test_the_listing_keeps_the_order_with_commands_loaded(run_cli):
    before = run_cli("--help").output
    cli.get_command(None, "restore")  # loading a command must not move it in the listing
    assert run_cli("--help").output == before
    names = [line.split()[0] for line in before.split("Commands:")[1].strip().splitlines()]
    assert names == list(COMMANDS) == cli.list_commands(None)


def test_help_lists_commands_one_line_each(run_cli):
    result = run_cli("--help")
    assert result.exit_code == 0
    commands = result.output.split("Commands:")[1].strip().splitlines()
    assert any(line.split()[0] == "simulate" for line in commands)
    assert all(len(line) <= 100 for line in commands)


def test_version(run_cli):
    result = run_cli("--version")
    assert result.exit_code == 0 and __version__ in result.output


def test_python_dash_m_works():
    proc = subprocess.run([sys.executable, "-m", "magcal", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and __version__ in proc.stdout


def test_simulate_writes_a_recording_and_summarises_the_ekf(run_cli, tmp_path):
    out = tmp_path / "sim.csv"
    result = run_cli("simulate", "-o", out, "--place", "B", "--seed", "4", "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    rec = read_recording(out)
    assert summary["rows"] == len(rec) and rec.metadata["place"] == "B"
    assert {"heading_true", "roll_true", "pitch_true"} <= set(rec.extra)
    # The EKF summary is measured against the truth columns, not made up.
    assert summary["ekf"]["roll_rms_deg"] < 1.0 and summary["ekf"]["pitch_rms_deg"] < 1.0
    assert abs(summary["ekf"]["turn_yaw_true_deg"] - 360) < 5
    assert 10 < summary["uncorrected_heading_rms_deg"] < 30


def test_simulate_options_shape_the_recording(run_cli, tmp_path):
    out = tmp_path / "sim.csv"
    result = run_cli("simulate", "-o", out, "--turns", "2", "--turn-time", "10", "--still-time", "2",
                     "--rate", "50", "--mag-rate", "10")
    assert result.exit_code == 0, result.output
    rec = read_recording(out)
    assert abs(rec.t[-1] - (2 + 20 + 2)) < 0.05
    assert abs(rec.rate_hz - 50) < 0.5
    assert 0.15 < rec.has_mag.mean() < 0.25
    assert "wrote" in result.output and "yaw over the turn" in result.output


def test_bad_option_is_a_usage_error(run_cli, tmp_path):
    result = run_cli("simulate", "-o", tmp_path / "x.csv", "--place", "Z")
    assert result.exit_code == 2
    assert "Traceback" not in result.output


def test_missing_output_is_a_usage_error(run_cli):
    result = run_cli("simulate")
    assert result.exit_code == 2 and "--output" in result.output
