"""Where magcal keeps files of its own when the user names no place: the platform's per-user data folder."""

from pathlib import Path

import platformdirs

APP_NAME = "magcal"


def default_backup_dir() -> Path:
    """The folder for backups of a board's calibration: platformdirs' user data path (on Linux
    $XDG_DATA_HOME/magcal/backups, else ~/.local/share/magcal/backups; the platform's own place elsewhere)."""
    return platformdirs.user_data_path(APP_NAME, appauthor=False) / "backups"


def default_journal_dir() -> Path:
    """The folder of write journals (magcal.journal): beside the backups, so every run against a board finds the
    journal of a write into it that was cut short, whatever --out folder it is given."""
    return platformdirs.user_data_path(APP_NAME, appauthor=False) / "journal"
