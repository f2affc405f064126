"""The README's two set-up commands stay true: the first runs the main job, the second is what .ci/run runs."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def setup_commands():
    block = re.search(r"```sh\n(.*?)```", (REPO / "README.md").read_text(encoding="utf-8"), re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def test_readme_opens_with_exactly_two_commands_and_ci_runs_the_second():
    commands = setup_commands()
    assert len(commands) == 2
    assert commands[1] in (REPO / ".ci" / "run").read_text(encoding="utf-8")


@pytest.mark.slow
def test_first_command_runs_the_guided_calibration_on_the_simulated_board(tmp_path):
    install, main_job = setup_commands()[0].split(" && ")
    assert "pip install" in install
    args = shlex.split(main_job)
    assert args[0] == "magcal"
    proc = subprocess.run([sys.executable, "-m", "magcal", *args[1:]], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "committed to the board" in proc.stdout
    written = {p.name.split("-")[0] for p in (tmp_path / "magcal-sessions").iterdir()}
    assert {"session", "calibration", "backup"} <= written
