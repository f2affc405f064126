"""magcal.outputs: what is at an output path is never destroyed."""

import errno
import os
import socket
import stat

import pytest

from magcal import outputs
from magcal.errors import OutputError
from magcal.outputs import open_atomic, open_streaming, output_path, write_text


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_a_new_file_is_written_with_the_umask_mode(tmp_path):
    path = tmp_path / "out.txt"
    write_text(path, "hello\n")
    assert path.read_text() == "hello\n"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    assert leftovers(tmp_path) == []


def test_replacing_a_file_keeps_its_permissions(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")
    path.chmod(0o640)
    write_text(path, "new")
    assert path.read_text() == "new" and stat.S_IMODE(path.stat().st_mode) == 0o640


@pytest.mark.parametrize("device", ["/dev/null", "/dev/full"])
def test_a_device_node_is_refused_and_left_alone(device):
    if not os.path.exists(device):
        pytest.skip(f"{device} does not exist here")
    before = os.stat(device)
    with pytest.raises(OutputError, match="is a character device, and magcal writes only regular files"):
        write_text(device, "x")
    after = os.stat(device)
    assert stat.S_ISCHR(after.st_mode) and after.st_ino == before.st_ino and after.st_rdev == before.st_rdev


def test_a_fifo_a_socket_and_a_folder_are_refused(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(OutputError, match=r"is a FIFO \(named pipe\)"):
        write_text(fifo, "x")  # opening a FIFO for writing would block; it must not even be opened
    assert stat.S_ISFIFO(fifo.stat().st_mode)

    sock_path = tmp_path / "sock"
    with socket.socket(socket.AF_UNIX) as sock:
        sock.bind(str(sock_path))
        with pytest.raises(OutputError, match="is a socket"):
            write_text(sock_path, "x")
    assert stat.S_ISSOCK(sock_path.stat().st_mode)

    with pytest.raises(OutputError, match="is a folder"):
        write_text(tmp_path, "x")
    assert leftovers(tmp_path) == []


def test_a_symlink_is_written_through_and_stays_a_link(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target.name)
    write_text(link, "new")
    assert link.is_symlink() and os.readlink(link) == "real.json"
    assert target.read_text() == "new"


def test_a_dangling_symlink_creates_its_target(tmp_path):
    link = tmp_path / "link.json"
    link.symlink_to("made.json")
    write_text(link, "new")
    assert link.is_symlink() and (tmp_path / "made.json").read_text() == "new"


def test_a_symlink_to_a_device_is_refused(tmp_path):
    link = tmp_path / "null"
    link.symlink_to("/dev/null")
    with pytest.raises(OutputError, match="character device"):
        write_text(link, "x")
    assert link.is_symlink()


def test_an_input_is_never_written_over_by_any_name(tmp_path):
    data = tmp_path / "rec.csv"
    data.write_text("t\n1\n")
    (tmp_path / "alias.csv").symlink_to("rec.csv")
    os.link(data, tmp_path / "hard.csv")
    (tmp_path / "sub").mkdir()
    for name in ("rec.csv", "alias.csv", "hard.csv", "sub/../rec.csv"):
        with pytest.raises(OutputError, match="is an input of this command"):
            write_text(tmp_path / name, "x", inputs=[data])
    assert data.read_text() == "t\n1\n"


def test_two_outputs_on_one_file_are_refused(tmp_path):
    with pytest.raises(OutputError, match="the same file, named for two outputs"):
        output_path(tmp_path / "a", others=[tmp_path / "a"])


def test_a_missing_folder_is_one_sentence(tmp_path):
    with pytest.raises(OutputError, match="the folder .* does not exist"):
        write_text(tmp_path / "no" / "such" / "out.json", "x")


def test_an_error_inside_the_block_leaves_the_old_file(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")
    with pytest.raises(ZeroDivisionError):
        with open_atomic(path) as out:
            out.write("half")
            1 / 0
    assert path.read_text() == "old" and leftovers(tmp_path) == []


@pytest.mark.parametrize("where, code", [("fsync", errno.ENOSPC), ("create", errno.EACCES), ("create", errno.EROFS)])
def test_a_failed_write_is_one_sentence_and_loses_nothing(tmp_path, monkeypatch, where, code):
    """A full disk (fsync fails) or a read-only folder (no temporary file): OutputError, the old file intact."""
    path = tmp_path / "out.txt"
    path.write_text("old")

    def fail(*args, **kwargs):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(outputs.os if where == "fsync" else outputs, "fsync" if where == "fsync" else
                        "_create_exclusive", fail)
    with pytest.raises(OutputError, match=rf"Cannot write .*out.txt \({os.strerror(code)}\); nothing was changed"):
        write_text(path, "new")
    assert path.read_text() == "old" and leftovers(tmp_path) == []


def test_a_read_only_folder_for_real(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders; the injected EACCES case covers the handling")
    folder = tmp_path / "ro"
    folder.mkdir()
    (folder / "out.txt").write_text("old")
    folder.chmod(0o555)
    try:
        with pytest.raises(OutputError, match="Permission denied"):
            write_text(folder / "out.txt", "new")
        assert (folder / "out.txt").read_text() == "old"
    finally:
        folder.chmod(0o755)


def test_streaming_into_a_new_file_writes_in_place(tmp_path):
    path = tmp_path / "rec.csv"
    out = open_streaming(path)
    out.write("a\n")
    out.flush()
    assert path.read_text() == "a\n"  # a crash from here on keeps the rows (tests/magcal/test_recording.py)
    out.close()
    assert path.read_text() == "a\n" and leftovers(tmp_path) == []


def test_streaming_over_an_old_file_replaces_it_only_at_the_end(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("old recording\n")
    out = open_streaming(path)
    out.write("new\n")
    out.flush()
    assert path.read_text() == "old recording\n" and len(leftovers(tmp_path)) == 1
    out.close()
    assert path.read_text() == "new\n" and leftovers(tmp_path) == []


def test_streaming_refuses_what_whole_writes_refuse(tmp_path):
    with pytest.raises(OutputError, match="character device"):
        open_streaming("/dev/null")
    data = tmp_path / "in.csv"
    data.write_text("x")
    with pytest.raises(OutputError, match="is an input"):
        open_streaming(data, inputs=[data])
