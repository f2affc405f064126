"""The one exit-code contract: which situation ends a command with which code.

Every command derives its code from here: magcal's errors carry one of these codes (magcal.errors), the CLI group
maps everything else (Ctrl-C, click's own usage errors, a crash) through `code_for_exception`, and the README's
table is `CONTRACT` (tests/magcal/test_exit_codes.py checks that the two agree and runs each command into each
situation).

130 for Ctrl-C is the shell's 128 + SIGINT, 141 for a closed output pipe its 128 + SIGPIPE (what `yes | head`
gives); 70 for a crash is EX_SOFTWARE from BSD sysexits.h ("internal software
error"), so a script can tell a bug from a refused calibration (1) or any other failure.
"""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    OK = 0
    CALIBRATION_REFUSED = 1
    USAGE = 2
    DEVICE = 3
    DECLINED = 4
    CRASH = 70
    INTERRUPTED = 130
    BROKEN_PIPE = 141


# (key, situation, code): the README's exit-code table, in this order; the key names the row for the tests.
CONTRACT: tuple[tuple[str, str, ExitCode], ...] = (
    ("ok", "success (including `--dry-run`)", ExitCode.OK),
    ("refused", "calibration refused: bad data, quality too low, or a calibration outside the physical bounds "
     "(`--force` overrides the bounds with a warning)", ExitCode.CALIBRATION_REFUSED),
    ("usage", "usage error: bad option, malformed device address or address option, malformed or missing input "
     "file", ExitCode.USAGE),
    ("output", "an output that cannot be written: not a regular file, the same file as an input, read-only "
     "folder, disk full (any file already there is left as it was)", ExitCode.USAGE),
    ("no_terminal", "no terminal to confirm a write (end of input, or `CI` set): pass `--yes`", ExitCode.USAGE),
    ("device", "device or transport error: no such port, no answer, cable pulled, the board refused a write",
     ExitCode.DEVICE),
    ("declined", "the write to the board was declined at the prompt (nothing was written)", ExitCode.DECLINED),
    ("crash", "unexpected crash (a bug): one line asks for a report with `magcal --debug ...`", ExitCode.CRASH),
    ("interrupted", "interrupted with Ctrl-C, SIGTERM or SIGHUP (a write is reverted or reported as below; `record` "
                    "keeps every row written so far)", ExitCode.INTERRUPTED),
    ("broken_pipe", "the program reading the output went away (e.g. output piped into `head`), silently",
     ExitCode.BROKEN_PIPE),
)
CODES = {key: code for key, _, code in CONTRACT}


BUG_REPORT = ("this is a bug in magcal; please report it with the output of the same command run as "
              "`magcal --debug ...`")


def crash_message(exc: BaseException) -> str:
    """The one line an unexpected exception gets instead of a traceback."""
    what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return f"unexpected error ({what}); {BUG_REPORT}."


def readme_table() -> str:
    """CONTRACT as the Markdown table the README carries."""
    rows = ["| situation | exit code |", "| --- | --- |"]
    rows += [f"| {situation} | {int(code)} |" for _, situation, code in CONTRACT]
    return "\n".join(rows)
