"""Writing an output file without ever destroying what is at its path.

Every file a command writes (`-o`, `--headings`, backups, the session files) goes through here:

- only regular files are written: a device node, FIFO, socket or folder at the path is refused, never replaced;
- an output that is the same file as one of the command's inputs (or as another of its outputs) is refused;
- a symlink is written through, to its target; the link itself stays;
- a whole file is written atomically: a temporary file in the target's folder, fsync, rename over the target,
  fsync of the folder. A failure (read-only folder, disk full) removes the temporary file and leaves the target
  as it was, and becomes one sentence (OutputError, exit 2).

Recordings streamed from a board are the one exception to "write it all, then rename": rows must reach the disk
while recording so that a crash keeps them. A new file is created exclusively (O_EXCL) and written in place; over
an existing file the rows go to a temporary file beside it that replaces the old one only when the recording
ends (`open_streaming`).

The standard library has the pieces (tempfile, os.replace) but no call that applies these rules together, hence
this module.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import secrets
import stat
from pathlib import Path

from magcal.errors import OutputError

# Mode of a new output before the umask, as open() would create it.
_NEW_FILE_MODE = 0o666


def _kind(mode: int) -> str | None:
    """What a non-regular file is, in words; None for a regular file."""
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return None if stat.S_ISREG(mode) else "not a regular file"


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet): compare where they would be
        return os.path.realpath(a) == os.path.realpath(b)


def output_path(path, *, inputs=(), others=()) -> Path:
    """Check that `path` may be written and return the file to write (a symlink's target).

    Call it before any slow work so a bad path is refused at once. `inputs` are the files the command reads,
    `others` its other outputs; neither may be the same file as `path`.
    """
    given = Path(path)
    target = Path(os.path.realpath(given))
    try:
        mode = os.stat(target).st_mode
    except FileNotFoundError:
        mode = None
    except OSError as exc:
        raise OutputError(f"Cannot write {given} ({exc.strerror or exc}); choose another path.") from None
    if mode is not None and _kind(mode) is not None:
        raise OutputError(f"{given} is {_kind(mode)}, and magcal writes only regular files there; "
                          "choose a file path.")
    if not target.parent.is_dir():
        raise OutputError(f"Cannot write {given}: the folder {target.parent} does not exist; create it or "
                          "choose another path.")
    for other in inputs:
        if other is not None and _same_file(target, Path(other)):
            raise OutputError(f"{given} is an input of this command ({other}), and magcal never writes over an "
                              "input; choose another output path.")
    for other in others:
        if other is not None and _same_file(target, Path(other)):
            raise OutputError(f"{given} and {other} are the same file, named for two outputs of this command; "
                              "give each output its own path.")
    return target


def _create_exclusive(path: Path, mode: int) -> int:
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), mode)


def _temporary_beside(target: Path, mode: int) -> tuple[Path, int]:
    for _ in range(100):
        tmp = target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")
        try:
            return tmp, _create_exclusive(tmp, mode)
        except FileExistsError:
            continue
    raise OSError(errno.EEXIST, "no free temporary name")


def _mode_for(target: Path) -> int:
    """Keep an existing file's permissions; a new one gets open()'s default (the umask applies)."""
    try:
        return stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        return _NEW_FILE_MODE


def _fsync_folder(folder: Path) -> None:
    """Make the rename itself durable; not every file system can open a folder, and the data is safe anyway."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _replace(tmp: Path, target: Path, given: Path) -> None:
    """Rename tmp over target, unless target turned into something else while we wrote."""
    with contextlib.suppress(FileNotFoundError):
        kind = _kind(os.stat(target).st_mode)
        if kind is not None:
            raise OutputError(f"{given} became {kind} while magcal was writing it, so it was left alone.")
    os.replace(tmp, target)
    _fsync_folder(target.parent)


def _write_error(given: Path, exc: OSError) -> OutputError:
    error = OutputError(f"Cannot write {given} ({exc.strerror or exc}); nothing was changed there, choose another "
                        "path or free some space.")
    error.reason = exc.strerror or str(exc)
    return error


@contextlib.contextmanager
def open_atomic(path, *, inputs=(), others=(), binary=False):
    """A file object for the whole of an output; on success it replaces `path` atomically (see the module text).

    An exception inside the block leaves `path` as it was. OSError becomes OutputError.
    """
    given = Path(path)
    target = output_path(given, inputs=inputs, others=others)
    try:
        tmp, fd = _temporary_beside(target, _mode_for(target))
    except OSError as exc:
        raise _write_error(given, exc) from None
    try:
        with os.fdopen(fd, "wb") if binary else io.open(fd, "w", encoding="utf-8", newline="\n") as out:
            yield out
            out.flush()
            os.fsync(out.fileno())
        _replace(tmp, target, given)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise _write_error(given, exc) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path, text: str, *, inputs=(), others=()) -> Path:
    """Write a whole text file (UTF-8, \\n line ends) atomically; returns the file written."""
    with open_atomic(path, inputs=inputs, others=others) as out:
        out.write(text)
    return Path(os.path.realpath(path))


class StreamingOutput:
    """A text file written row by row that a crash cannot empty (see the module text); close() finishes it."""

    def __init__(self, path, *, inputs=(), others=()):
        self.given = Path(path)
        self.target = output_path(self.given, inputs=inputs, others=others)
        try:
            try:
                fd = _create_exclusive(self.target, _NEW_FILE_MODE)
                self._tmp = None
            except FileExistsError:  # replace the old file only once the new one is complete
                self._tmp, fd = _temporary_beside(self.target, _mode_for(self.target))
        except OSError as exc:
            raise _write_error(self.given, exc) from None
        self.file = io.open(fd, "w", encoding="utf-8", newline="\n")

    @property
    def closed(self) -> bool:
        return self.file.closed

    def write(self, text: str) -> None:
        self.file.write(text)

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        """Flush, fsync and, when it was written beside an old file, put it in that file's place."""
        if self.file.closed:
            return
        try:
            with self.file:
                self.file.flush()
                os.fsync(self.file.fileno())
            if self._tmp is not None:
                _replace(self._tmp, self.target, self.given)
        except OSError as exc:
            if self._tmp is None:
                raise _write_error(self.given, exc) from None
            raise OutputError(f"Cannot finish {self.given} ({exc.strerror or exc}); the old file there was left "
                              f"as it was, and the new rows are in {self._tmp}.") from None

    def discard(self) -> None:
        """Stop before anything worth keeping was written: remove the file this object created (the new file, or
        the temporary one beside an old file, which stays as it was)."""
        with contextlib.suppress(OSError):
            self.file.close()
        with contextlib.suppress(OSError):
            (self.target if self._tmp is None else self._tmp).unlink()

    def abandon(self) -> Path:
        """Stop after a failed write without replacing anything; returns the file that holds the rows so far."""
        with contextlib.suppress(OSError):
            self.file.close()
        return self.target if self._tmp is None else self._tmp


def open_streaming(path, *, inputs=(), others=()) -> StreamingOutput:
    return StreamingOutput(path, inputs=inputs, others=others)
