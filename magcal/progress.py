"""Progress of long steps (reading a large log, a long fit), drawn with tqdm on stderr, only for a person watching.

The rule: a bar is drawn only when stderr is a terminal, the command is not printing for a script (`--json`), and
the step has taken longer than DELAY_S; otherwise nothing at all is written. Commands with `--json` run their work
inside `quiet(as_json)`; the environment variable MAGCAL_PROGRESS=off (or 0, no) turns bars off everywhere, for
people who run magcal on a terminal but record its stderr.

    with progress(total_bytes, "reading flight.bin", unit="B") as advance:
        for chunk in chunks:
            ...
            advance(len(chunk))
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import sys
from collections.abc import Callable, Iterator

DELAY_S = 1.0  # steps shorter than this never show a bar
ENVIRONMENT_SWITCH = "MAGCAL_PROGRESS"
DELAY_ENVIRONMENT = "MAGCAL_PROGRESS_DELAY_S"  # for tests and demos: another delay, in seconds

_quiet = contextvars.ContextVar("magcal_progress_quiet", default=False)


@contextlib.contextmanager
def quiet(on: bool = True) -> Iterator[None]:
    """No progress bars inside this block when `on` (a command in --json mode)."""
    token = _quiet.set(bool(on) or _quiet.get())
    try:
        yield
    finally:
        _quiet.reset(token)


def shown(stream=None) -> bool:
    """Whether a bar would be drawn now, on `stream` (stderr by default)."""
    stream = sys.stderr if stream is None else stream
    if _quiet.get() or os.environ.get(ENVIRONMENT_SWITCH, "").strip().lower() in ("0", "off", "no", "false"):
        return False
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


@contextlib.contextmanager
def progress(total: float | None, description: str, unit: str = "it", stream=None) -> Iterator[Callable[[float], None]]:
    """A context manager that yields `advance(amount)`; a bar is drawn (see the module's rule) and closed on exit.
    unit "B" counts bytes and shows them scaled (kB, MB)."""
    stream = sys.stderr if stream is None else stream
    if not shown(stream):
        yield _ignore
        return
    from tqdm import tqdm  # imported only when a bar is drawn: the CLI starts faster without it

    bar = tqdm(total=total, desc=description, unit=unit, unit_scale=unit == "B", unit_divisor=1000,
               file=stream, delay=_delay_s(), leave=False)
    try:
        yield bar.update
    finally:
        bar.close()


def _delay_s() -> float:
    try:
        return max(0.0, float(os.environ.get(DELAY_ENVIRONMENT, DELAY_S)))
    except ValueError:
        return DELAY_S


def _ignore(_amount: float) -> None:
    pass
