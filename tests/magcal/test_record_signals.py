"""`magcal record` stopped by SIGTERM or SIGHUP keeps its rows in the named file, as Ctrl-C does (exit 130): over an
existing file the new rows used to stay hidden in a .tmp file beside it."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_stops_record_with_every_row_in_the_named_file(signum, tmp_path):
    out = tmp_path / "rec.csv"
    out.write_text("an older recording\n")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.Popen([sys.executable, "-m", "magcal", "record", "sim://", "-o", str(out)], cwd=tmp_path,
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # rows are flushed every 0.5 s into the file beside the old one
            partial = [p for p in tmp_path.iterdir() if p.name.endswith(".tmp") and p.stat().st_size > 2000]
            if partial or child.poll() is not None:
                break
            time.sleep(0.1)
        child.send_signal(signum)
        stdout, stderr = child.communicate(timeout=60)
    finally:
        child.kill()
    assert child.returncode == 130, stderr
    assert "interrupted, everything before it was kept" in stdout
    assert [p.name for p in tmp_path.iterdir()] == ["rec.csv"]  # no hidden .tmp left
    lines = out.read_text().splitlines()
    assert lines[0].startswith("# device: sim://") and len(lines) > 20
