"""Progress bars (magcal/progress.py): drawn on a terminal, never in a pipe, with --json or with MAGCAL_PROGRESS=off;
and through `magcal convert` reading a DataFlash log."""

import fcntl
import io
import os
import select
import struct
import subprocess
import sys
import termios

import pytest

from magcal import progress as progress_module
from magcal.progress import progress, quiet, shown
from tests.conftest import REPO
from tests.doubles.pseudo_terminal import close_fds

EXCERPT = REPO / "fixtures" / "logs" / "log171_excerpt.bin"


@pytest.fixture
def terminal():
    """(a text stream on a pseudo-terminal's slave side, a function that reads what reached the master side)."""
    master, slave = os.openpty()
    stream = os.fdopen(slave, "w", buffering=1)

    def read():
        stream.flush()
        chunks = []
        while True:
            ready, _, _ = select.select([master], [], [], 0.2)
            if not ready:
                break
            chunks.append(os.read(master, 65536))
        return b"".join(chunks).decode(errors="replace")

    yield stream, read
    stream.close()
    close_fds(master)


def run_steps(stream):
    with progress(1000, "reading test.bin", unit="B", stream=stream) as advance:
        for _ in range(10):
            advance(100)


def test_a_bar_on_a_terminal(terminal, monkeypatch):
    monkeypatch.setattr(progress_module, "DELAY_S", 0.0)
    monkeypatch.delenv("MAGCAL_PROGRESS", raising=False)
    monkeypatch.delenv("MAGCAL_PROGRESS_DELAY_S", raising=False)
    stream, read = terminal
    assert shown(stream)
    run_steps(stream)
    text = read()
    assert "reading test.bin:" in text and "%|" in text


def test_nothing_in_a_pipe_or_a_file(monkeypatch):
    monkeypatch.setattr(progress_module, "DELAY_S", 0.0)
    stream = io.StringIO()
    assert not shown(stream)
    run_steps(stream)
    assert stream.getvalue() == ""


@pytest.mark.parametrize("how", ["json", "environment"])
def test_nothing_with_json_or_when_switched_off(terminal, monkeypatch, how):
    monkeypatch.setattr(progress_module, "DELAY_S", 0.0)
    stream, read = terminal
    if how == "environment":
        monkeypatch.setenv("MAGCAL_PROGRESS", "off")
        run_steps(stream)
    else:
        with quiet(True):
            assert not shown(stream)
            run_steps(stream)
        assert shown(stream)  # only inside the block
    assert read() == ""


def test_short_steps_show_nothing(terminal, monkeypatch):
    """Under the delay (a second by default) no bar appears at all."""
    monkeypatch.delenv("MAGCAL_PROGRESS_DELAY_S", raising=False)
    stream, read = terminal
    run_steps(stream)
    assert read() == ""


def _convert_on_a_terminal(tmp_path, *options):
    """Run `magcal convert` with stderr on a pseudo-terminal and the delay at zero; what the terminal received."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))  # a terminal has a size; tqdm uses it
    env = {**os.environ, "PYTHONPATH": str(REPO), "MAGCAL_PROGRESS_DELAY_S": "0"}
    env.pop("MAGCAL_PROGRESS", None)
    try:
        done = subprocess.run([sys.executable, "-m", "magcal", "convert", str(EXCERPT), "-o", str(tmp_path / "x.csv"),
                               *options], stdout=subprocess.PIPE, stderr=slave, env=env, timeout=60, cwd=tmp_path)
        chunks = []
        while select.select([master], [], [], 0.2)[0]:
            chunks.append(os.read(master, 65536))
    finally:
        close_fds(master, slave)
    return done, b"".join(chunks).decode(errors="replace")


@pytest.mark.slow
def test_convert_shows_reading_progress_on_a_terminal_only_without_json(tmp_path):
    done, terminal_text = _convert_on_a_terminal(tmp_path)
    assert done.returncode == 0 and "reading log171_excerpt.bin" in terminal_text
    done, terminal_text = _convert_on_a_terminal(tmp_path, "--json")
    assert done.returncode == 0 and terminal_text == ""


def test_convert_in_a_pipe_writes_no_progress(run_cli, tmp_path, monkeypatch):
    monkeypatch.setattr(progress_module, "DELAY_S", 0.0)
    result = run_cli("convert", EXCERPT, "-o", tmp_path / "x.csv")
    assert result.exit_code == 0 and result.stderr == ""
