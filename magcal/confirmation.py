"""Asking before a write into a board, the same way in `calibrate`, `flash` and `restore`.

Three outcomes, each with its code in magcal.exit_codes: yes (the write goes ahead), no (Declined, exit 4), and
no one to ask (ConfirmationUnavailable, exit 2: end of input, e.g. `</dev/null`, or CI set), which tells the user
to pass --yes. Ctrl-C at the question stays a KeyboardInterrupt (exit 130).

click.confirm is not used because it turns both end of input and Ctrl-C into the same Abort, and those two must
end differently.
"""

from __future__ import annotations

import os
import sys

import click

from magcal.errors import ConfirmationUnavailable, Declined

YES = ("y", "yes")
NO = ("", "n", "no")


def _under_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def _is_terminal(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # closed or not a real file
        return False


def answer_ahead(what: str, err: bool = True) -> str | None:
    """For a command that works long before it asks (calibrate): refuse at once when nobody can answer.

    A terminal is asked later (None). Without one, the answer is whatever stdin holds (`echo y | magcal ...`): its
    first line is read now and returned, to be passed to confirm_write(answer=); end of input or CI refuses now
    (ConfirmationUnavailable, exit 2) instead of after minutes of work.
    """
    if _under_ci():
        raise ConfirmationUnavailable(f"{what}: CI is set, so magcal does not ask for confirmation; pass --yes to "
                                      "write to the board (or --dry-run to write nothing).")
    if _is_terminal(sys.stdin):
        return None
    line = sys.stdin.readline()
    if not line:
        raise ConfirmationUnavailable(f"{what}: there is no terminal to confirm the write on (end of input), so "
                                      "nothing was started; pass --yes to write without being asked.")
    return line


def confirm_write(question: str, *, yes: bool, what: str = "Nothing was written", err: bool = True,
                  answer: str | None = None) -> None:
    """Return when the write may go ahead; raise Declined or ConfirmationUnavailable otherwise.

    `question` is asked on stderr unless `err` is False (stdout may carry --json). `what` starts the refusal.
    `answer`: the first answer, read ahead by answer_ahead (it is shown after the question, as a pipe's is).
    """
    if yes:
        return
    if _under_ci():
        raise ConfirmationUnavailable(f"{what}: CI is set, so magcal does not ask for confirmation; pass --yes to "
                                      "write to the board.")
    while True:
        click.echo(f"{question} [y/N]: ", nl=False, err=err)
        line, answer = (answer, None) if answer is not None else (sys.stdin.readline(), None)
        if not _is_terminal(sys.stdin):  # a terminal echoes the answer and its Enter; a pipe does not
            click.echo(line.rstrip("\r\n"), err=err)
        if not line:  # end of input: nobody is there to answer
            raise ConfirmationUnavailable(f"{what}: there is no terminal to confirm the write on (end of input); "
                                          "pass --yes to write without being asked.")
        answer = line.strip().lower()
        if answer in YES:
            return
        if answer in NO:
            raise Declined(f"{what} because the write was declined; pass --yes to write without being asked.")
        click.echo("Please answer y or n.", err=err)
