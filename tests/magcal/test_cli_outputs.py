"""Every command's output option goes through magcal.outputs: a FIFO
is refused and left alone, a symlink is written through and stays a link, an input is never written over, and a
read-only folder or a full disk is one sentence with exit 2 that leaves the old file as it was."""

import errno
import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from magcal import outputs
from magcal.cli import cli

# command -> function(inputs folder, output path) -> argv; each writes exactly one output at the path
WRITERS = {
    "simulate -o": lambda i, out: ["simulate", "-o", out, "--still-time", "1", "--turn-time", "4"],
    "fit -o": lambda i, out: ["fit", i / "turn.csv", "--method", "conventional", "-o", out],
    "fit --headings": lambda i, out: ["fit", i / "turn.csv", "--method", "conventional", "--headings", out],
    "heading -o": lambda i, out: ["heading", i / "turn.csv", "-c", i / "fit.json", "-o", out],
    "export -o": lambda i, out: ["export", i / "fit.json", "--format", "c", "-o", out],
    "read -o": lambda i, out: ["read", "sim://", "-o", out],
    "record -o": lambda i, out: ["record", "sim://", "--duration", "0.2", "-o", out],
    "plot -o": lambda i, out: ["plot", i / "turn.csv", "-c", i / "fit.json", "--methods", "conventional", "-o", out],
}
# The input of the same command that an output must never replace.
INPUTS = {"fit -o": "turn.csv", "fit --headings": "turn.csv", "heading -o": "fit.json", "export -o": "fit.json",
          "plot -o": "turn.csv"}


def needs(writer):
    """The plot extra (matplotlib) is optional; without it `plot` says so before looking at its output."""
    if writer.startswith("plot"):
        pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def inputs(short_turn_files):
    return short_turn_files


def run(argv):
    return CliRunner().invoke(cli, [str(a) for a in argv], prog_name="magcal")


def one_sentence(result):
    assert "Traceback" not in result.output and result.exception is None or isinstance(result.exception, SystemExit)
    lines = [line for line in result.stderr.splitlines() if line.startswith("magcal: ")]
    assert len(lines) == 1, result.stderr
    return lines[0]


def leftovers(folder):
    return [p.name for p in Path(folder).iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize("writer", WRITERS)
def test_a_fifo_is_refused_and_left_alone(writer, inputs, tmp_path):
    needs(writer)
    fifo = tmp_path / "out"
    os.mkfifo(fifo)
    result = run(WRITERS[writer](inputs, fifo))
    assert result.exit_code == 2
    assert "is a FIFO (named pipe), and magcal writes only regular files" in one_sentence(result)
    assert fifo.is_fifo()


@pytest.mark.parametrize("writer", WRITERS)
def test_a_symlink_is_written_through(writer, inputs, tmp_path):
    needs(writer)
    target = tmp_path / "target"
    target.write_text("old")
    link = tmp_path / "link"
    link.symlink_to(target.name)
    result = run(WRITERS[writer](inputs, link))
    assert result.exit_code == 0, result.output
    assert link.is_symlink() and os.readlink(link) == "target"
    assert target.read_bytes() != b"old" and target.stat().st_size > 0


@pytest.mark.parametrize("writer", INPUTS)
def test_an_input_is_never_written_over(writer, inputs, tmp_path):
    needs(writer)
    source = tmp_path / INPUTS[writer]
    source.write_bytes((inputs / INPUTS[writer]).read_bytes())
    before = source.read_bytes()
    local = tmp_path
    for name in ("turn.csv", "fit.json"):
        if not (local / name).exists():
            (local / name).write_bytes((inputs / name).read_bytes())
    result = run(WRITERS[writer](local, source))
    assert result.exit_code == 2 and "never writes over an input" in one_sentence(result)
    assert source.read_bytes() == before


def test_the_issues_case_fit_headings_onto_its_own_recording(inputs, tmp_path):
    same = tmp_path / "same.csv"
    same.write_bytes((inputs / "turn.csv").read_bytes())
    result = run(["fit", same, "--headings", same])
    assert result.exit_code == 2 and same.read_bytes() == (inputs / "turn.csv").read_bytes()


@pytest.mark.parametrize("writer", WRITERS)
@pytest.mark.parametrize("failure", ["read-only folder", "disk full"])
def test_a_failed_write_is_one_sentence_and_keeps_the_old_file(writer, failure, inputs, tmp_path, monkeypatch):
    """Root can write into a read-only folder, so the folder's EACCES is injected where the file is created;
    a full disk fails the fsync that every output ends with."""
    needs(writer)
    out = tmp_path / "out"
    out.write_text("old")
    code = errno.EACCES if failure == "read-only folder" else errno.ENOSPC

    def fail(*args, **kwargs):
        raise OSError(code, os.strerror(code))

    if failure == "read-only folder":
        monkeypatch.setattr(outputs, "_temporary_beside", fail)
    else:
        monkeypatch.setattr(outputs.os, "fsync", fail)
    result = run(WRITERS[writer](inputs, out))
    assert result.exit_code == 2, result.output
    assert os.strerror(code) in one_sentence(result)
    assert out.read_text() == "old"
    if writer != "record -o":  # a recording cut by a full disk keeps its rows in the temporary file, and says so
        assert leftovers(tmp_path) == []


def test_simulate_into_dev_full_is_refused():
    result = run(["simulate", "-o", "/dev/full"])
    assert result.exit_code == 2 and "is a character device" in one_sentence(result)


def test_a_disk_that_fills_up_during_a_recording_keeps_the_rows_and_the_old_file(tmp_path, monkeypatch):
    from magcal.recording import RecordingWriter, read_recording

    out = tmp_path / "rec.csv"
    out.write_text("old")
    real = RecordingWriter.write_row
    calls = {"n": 0}

    def write_row(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] > 10:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(RecordingWriter, "write_row", write_row)
    result = run(["record", "sim://", "-o", out, "--duration", "1"])
    assert result.exit_code == 2, result.output
    message = one_sentence(result)
    assert "No space left on device" in message and "the 10 rows written so far are in" in message
    assert out.read_text() == "old"
    kept = Path(message.rsplit(" are in ", 1)[1].rstrip("."))
    assert kept.parent == tmp_path and len(read_recording(kept)) == 10


EMPTY_OUTPUTS = {
    "fit -o": lambda i: ["fit", i / "turn.csv", "-o", ""],
    "fit --headings": lambda i: ["fit", i / "turn.csv", "--headings", ""],
    "heading -o": lambda i: ["heading", i / "turn.csv", "-c", i / "fit.json", "-o", ""],
    "export -o": lambda i: ["export", i / "fit.json", "--format", "c", "-o", ""],
    "read -o": lambda i: ["read", "sim://", "-o", ""],
    "flash --backup-dir": lambda i: ["flash", i / "fit.json", "sim://", "--yes", "--backup-dir", ""],
    "record -o": lambda i: ["record", "sim://", "--duration", "0.2", "-o", ""],
    "simulate -o": lambda i: ["simulate", "-o", ""],
    "plot -o": lambda i: ["plot", i / "turn.csv", "-o", ""],
    "convert -o": lambda i: ["convert", i / "turn.csv", "-o", ""],
    "calibrate --out": lambda i: ["calibrate", "sim://", "--yes", "--out", ""],
}


@pytest.mark.parametrize("command", EMPTY_OUTPUTS)
def test_an_empty_output_path_is_refused_not_ignored(command, inputs):
    result = run(EMPTY_OUTPUTS[command](inputs))
    assert result.exit_code == 2, result.output
    assert "an empty path names no file" in result.output
