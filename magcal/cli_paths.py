"""The click type of every path option a command writes to (`-o`, `--headings`, `--out`, `--backup-dir`).

click.Path takes an empty string as a path, which the commands then read as "option not given" and skip without a
word; `-o ""` (a shell variable that was never set) must instead be refused, exit 2, naming the option.
"""

from __future__ import annotations

import click


class OutputPath(click.Path):
    """click.Path that refuses an empty value."""

    def convert(self, value, param, ctx):
        if isinstance(value, str) and not value.strip():
            self.fail("an empty path names no file; give a path, or leave the option out.", param, ctx)
        return super().convert(value, param, ctx)
