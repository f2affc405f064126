"""Shared fixtures: a simulated recording, the real BROAD excerpts, the C board emulator and a CLI runner."""

from pathlib import Path

import pytest
from click.testing import CliRunner

from magcal.cli import cli
from magcal.fit import fit
from magcal.recording import write_recording
from magcal.simulation import simulated_recording
from tests.doubles.emulator import emulator_path

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data" / "broad"


@pytest.fixture(autouse=True)
def private_user_data(tmp_path_factory, monkeypatch):
    """The user data folder (default backups, write journals: magcal.paths) is a fresh one for each test, so a
    journal a test leaves behind never meets another test, nor the user's own."""
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path_factory.mktemp("user-data")))


@pytest.fixture(scope="session")
def sim_recording():
    """One simulated turn at place A (seed 1), as a magcal Recording with truth columns."""
    return simulated_recording(place="A", seed=1)


@pytest.fixture
def broad_file():
    """Path to a real BROAD recording, or skip when the shared data is not beside the repository."""
    def get(name="broad_01_slow_rotation.csv"):
        path = SHARED_DATA / name
        if not path.exists():
            pytest.skip(f"shared data {path} is not present")
        return path

    return get


@pytest.fixture(scope="session")
def short_turn_files(tmp_path_factory):
    """A folder with turn.csv (a short simulated turn at place A) and fit.json (its conventional calibration)."""
    folder = tmp_path_factory.mktemp("inputs")
    turn = simulated_recording(place="A", seed=1, still_s=1.0, turn_s=12.0)
    write_recording(folder / "turn.csv", turn)
    fit(turn, method="conventional").calibration.save(folder / "fit.json")
    return folder


@pytest.fixture(scope="session")
def emulator(tmp_path_factory):
    """The C board emulator's binary, built once for the whole run; skips when no C compiler is here."""
    binary = emulator_path(tmp_path_factory.mktemp("emulator-build"))
    if binary is None:
        pytest.skip("the C board emulator cannot be built here")
    return binary


@pytest.fixture
def run_cli():
    """Run `magcal ARGS` in-process with click's test runner; returns the click Result (exit_code, stdout, stderr)."""
    def run(*args, input=None):
        return CliRunner().invoke(cli, [str(a) for a in args], input=input, prog_name="magcal")

    return run
